//! The decoding step: a hashed file read with its steps going straight into
//! uncommitted data files.

use super::discovery::legacy_identity;
use super::known::Known;
use super::staged::{Batches, Prepared, Staging};
use crate::batches::{episodes_batch, sources_batch, SourceInfo};
use crate::error::{arrow_error, IngestError};
use crate::source::{SourceMeta, SourceReader};
use crate::step_files::StepFiles;
use raid_schemas::layout::STEPS;
use raid_schemas::EpisodeId;
use raid_store::{StagedFiles, Store};
use std::path::Path;

/// Files hashed ahead of the decoder: enough to keep it fed, few enough that a
/// run that stops early has not read much more than it used.
pub(super) const HASH_AHEAD: usize = 2;

/// Reads sources on the reader thread, writing their steps into uncommitted data
/// files of the store's `steps` table as they are decoded.
pub(super) struct Stager {
    pub(super) store: Store,
    pub(super) runtime: tokio::runtime::Handle,
    /// Writing tasks a source may use at most: one per core.
    pub(super) writers: usize,
}

impl Stager {
    /// Decodes and stages one hashed file, unless its bytes are `known`; a source
    /// at a known URI whose bytes changed is refused unless `replace` (then it
    /// supersedes the old version when it commits).
    pub(super) fn prepare(
        &self,
        reader: &dyn SourceReader,
        (path, hashed): (&Path, Result<(String, u64), IngestError>),
        uri: &str,
        dataset: Option<&str>,
        (known, replace): (&Known, bool),
    ) -> Prepared {
        let file = path.display().to_string();
        let (sha256, bytes) = match hashed {
            Ok(h) => h,
            Err(e) => {
                return Prepared {
                    path: path.to_path_buf(),
                    sha256: String::new(),
                    bytes: 0,
                    content: Err(e),
                }
            }
        };
        let changed = known.changed_from(uri, &sha256).filter(|_| !replace);
        // A folder ingested by an earlier release is known by its identity then.
        let (sha256, changed) = match changed {
            Some(old) if path.is_dir() && legacy_identity(path).as_ref() == Some(&old.sha256) => {
                (old.sha256.clone(), None)
            }
            other => (sha256, other),
        };
        let content = if known.shas.contains(&sha256) {
            Ok(None)
        } else if let Some(old) = changed {
            Err(IngestError::Changed {
                file,
                old: old.sha256.clone(),
                new: sha256.clone(),
                dataset: old.dataset.clone(),
            })
        } else {
            let src = SourceInfo {
                uri: uri.to_string(),
                sha256: sha256.clone(),
                format: reader.format(),
            };
            self.stage(reader, path, &src, bytes, dataset).map(Some)
        };
        Prepared {
            path: path.to_path_buf(),
            sha256,
            bytes,
            content,
        }
    }

    /// Reads `path` with its steps going straight into data files (the last of them
    /// still being encoded when this returns); on any error the files written so
    /// far are removed.
    fn stage(
        &self,
        reader: &dyn SourceReader,
        path: &Path,
        src: &SourceInfo,
        bytes: u64,
        dataset: Option<&str>,
    ) -> Result<Staging, IngestError> {
        let file = path.display().to_string();
        let mut sink = StepFiles::new(&self.store, &self.runtime, self.writers, src, &file);
        let read = reader
            .read_into(path, dataset, &mut sink)
            .and_then(|meta| source_rows(src, &file, bytes, meta));
        let files = sink.finish();
        match read {
            Ok(rows) => Ok(Staging { rows, files }),
            Err(e) => {
                // Nothing of a bad source stays: wait for its writers, remove their files.
                let store = &self.store;
                self.runtime.block_on(async {
                    if let Ok(staged) = files.wait().await {
                        store.discard_staged(STEPS, staged).await;
                    }
                });
                Err(e)
            }
        }
    }
}

/// The `sources` and `episodes` rows of a source read into `meta` (its steps are
/// not in the result: the caller puts its staged files there).
pub(super) fn source_rows(
    src: &SourceInfo,
    file: &str,
    bytes: u64,
    meta: SourceMeta,
) -> Result<Batches, IngestError> {
    let eps = meta.episodes;
    let source =
        sources_batch(src, bytes, eps.len(), &meta.attrs).map_err(|e| arrow_error(file, e))?;
    let episodes = episodes_batch(src, &eps).map_err(|e| arrow_error(file, e))?;
    let episode_ids = eps
        .iter()
        .map(|e| EpisodeId::derive(&src.sha256, &e.meta.demo_key).to_string())
        .collect();
    Ok(Batches {
        source,
        episodes,
        steps: StagedFiles::default(),
        episode_ids,
        n_steps: eps.iter().map(|e| e.len).sum(),
        uri: src.uri.clone(),
    })
}
