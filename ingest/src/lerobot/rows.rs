//! An episode's rows of its data file. The data files are loaded one at a time
//! (a v3.0 file holds many episodes, read in order), and each episode's rows are
//! checked against what `meta/episodes` says of it.

use super::data::frames;
use super::info::{Info, Kind};
use super::meta::{read_parquet, Episode};
use super::paths::data_file;
use crate::error::IngestError;
use deltalake::arrow::array::{BooleanArray, RecordBatch};
use deltalake::arrow::compute::{concat_batches, filter_record_batch};
use raid_store::columns::i64s;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The data file last loaded, with its rows and each row's `episode_index`.
#[derive(Default)]
pub struct DataRows {
    loaded: Option<(PathBuf, RecordBatch, Vec<i64>)>,
}

impl DataRows {
    /// `episode`'s rows, in frame order, and the name of their file. Loading a file
    /// checks that every episode in it is one `listed` (the episodes' indices in
    /// `meta/episodes`); the rows are checked against the episode's length, frame
    /// indices and (v3.0) its span of the global `index`.
    pub fn of(
        &mut self,
        (dir, info): (&Path, &Info),
        episode: &Episode,
        listed: &BTreeSet<i64>,
    ) -> Result<(String, RecordBatch), IngestError> {
        let path = data_file(dir, info, episode)?;
        if self.loaded.as_ref().is_none_or(|(p, _, _)| *p != path) {
            let loaded = load(&path, episode, listed)?;
            check_features(info, &loaded.0, &loaded.1, episode)?;
            self.loaded = Some(loaded);
        }
        let (path, all, episodes) = self.loaded.as_ref().expect("loaded above");
        let file = path.display().to_string();
        let mask: BooleanArray = episodes.iter().map(|e| Some(*e == episode.index)).collect();
        let rows = filter_record_batch(all, &mask).map_err(|e| {
            IngestError::invalid(&file, format!("episode {}", episode.index), e.to_string())
        })?;
        check_rows(&file, episode, &rows)?;
        Ok((file, rows))
    }
}

/// The rows of the data file at `path` (which `episode` is in), and each row's
/// episode, every one of them `listed`.
fn load(
    path: &Path,
    episode: &Episode,
    listed: &BTreeSet<i64>,
) -> Result<(PathBuf, RecordBatch, Vec<i64>), IngestError> {
    let file = path.display().to_string();
    if !path.is_file() {
        return Err(IngestError::invalid(
            &file,
            format!("episode {}", episode.index),
            "the data file is missing",
        ));
    }
    let batches = read_parquet(path)?;
    let schema = match batches.first() {
        Some(b) => b.schema(),
        None => {
            return Err(IngestError::invalid(
                &file,
                format!("episode {}", episode.index),
                "the data file has no rows",
            ))
        }
    };
    let all = concat_batches(&schema, &batches)
        .map_err(|e| IngestError::invalid(&file, "(the file)", e.to_string()))?;
    let episodes = i64s(&all, "episode_index")
        .map_err(|e| IngestError::invalid(&file, "episode_index", e.to_string()))?
        .values()
        .to_vec();
    if let Some(stray) = episodes.iter().find(|e| !listed.contains(e)) {
        return Err(IngestError::invalid(
            &file,
            format!("episode {stray}, episode_index"),
            "the data has rows of this episode, but meta/episodes does not list it",
        ));
    }
    Ok((path.to_path_buf(), all, episodes))
}

/// Checks that every feature `info.json` lists outside the videos is a column of
/// the data file at `path` (whose first episode is `episode`).
fn check_features(
    info: &Info,
    path: &Path,
    all: &RecordBatch,
    episode: &Episode,
) -> Result<(), IngestError> {
    let absent = info
        .features
        .iter()
        .find(|(key, f)| f.kind != Kind::Video && all.column_by_name(key).is_none());
    match absent {
        Some((key, _)) => Err(IngestError::invalid(
            &path.display().to_string(),
            format!("episode {}, {key}", episode.index),
            "meta/info.json lists this feature, but the data file has no such column",
        )),
        None => Ok(()),
    }
}

/// Checks `rows` (of `file`) against `episode`: as many as its length, frame
/// indices 0, 1, ... in order, and (v3.0) the global `index` span it claims.
fn check_rows(file: &str, episode: &Episode, rows: &RecordBatch) -> Result<(), IngestError> {
    let at = |field: &str| format!("episode {}, {field}", episode.index);
    let n = rows.num_rows() as i64;
    if n != episode.length {
        return Err(IngestError::invalid(
            file,
            at("episode_index"),
            format!(
                "meta/episodes says the episode has {} frames; the data has {n} rows of it",
                episode.length
            ),
        ));
    }
    if n == 0 {
        return Ok(()); // an empty episode is refused as one by the step checks
    }
    let f = frames(file, rows)?;
    if let Some(i) = (0..f.frame_index.len()).find(|&i| f.frame_index[i] != i as i64) {
        return Err(IngestError::invalid(
            file,
            at("frame_index"),
            format!(
                "row {i} of the episode has frame_index {}, {i} expected",
                f.frame_index[i]
            ),
        ));
    }
    if let (Some((_, (from, to))), Some(_)) = (episode.data, rows.column_by_name("index")) {
        let index = i64s(rows, "index")
            .map_err(|e| IngestError::invalid(file, at("index"), e.to_string()))?;
        let (first, last) = (index.value(0), index.value(index.len() - 1));
        if first != from || last + 1 != to {
            return Err(IngestError::invalid(
                file,
                at("index"),
                format!(
                    "the rows are index {first}..{}, but meta/episodes says {from}..{to}",
                    last + 1
                ),
            ));
        }
    }
    Ok(())
}
