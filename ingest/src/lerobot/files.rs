//! The files of a LeRobot dataset that its reader reads, and so its identity:
//! every regular file under `meta/`, and the data and video files that the
//! metadata names for its episodes (each checked to stay inside the dataset and
//! to be a regular file). A README, a store kept in the dataset's folder or any
//! other file beside them is not part of the dataset.

use super::info::{read_info, Kind};
use super::meta::read_episodes;
use super::paths::{data_file, video_file};
use crate::error::IngestError;
use crate::source_path::{is_regular_file, regular_files};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The files of the dataset at `dir`, sorted.
pub fn dataset_files(dir: &Path) -> Result<Vec<PathBuf>, IngestError> {
    let info = read_info(dir)?;
    let episodes = read_episodes(dir, &info)?;
    let meta = dir.join("meta");
    let mut files: BTreeSet<PathBuf> = regular_files(&meta)
        .map_err(|error| IngestError::Io {
            file: meta.display().to_string(),
            error,
        })?
        .into_iter()
        .collect();
    let videos: Vec<&str> = info
        .features
        .iter()
        .filter(|(_, f)| f.kind == Kind::Video)
        .map(|(k, _)| k.as_str())
        .collect();
    for episode in &episodes {
        let mut named = vec![(data_file(dir, &info, episode)?, "data file")];
        for key in &videos {
            named.push((video_file(dir, &info, episode, key)?, "video file"));
        }
        for (path, what) in named {
            if files.contains(&path) {
                continue;
            }
            if !is_regular_file(&path) {
                let why = match path.exists() {
                    true => "is not a regular file; only files are read",
                    false => "is missing",
                };
                return Err(IngestError::invalid(
                    &path.display().to_string(),
                    format!("episode {}", episode.index),
                    format!("the {what} the metadata names {why}"),
                ));
            }
            files.insert(path);
        }
    }
    Ok(files.into_iter().collect())
}
