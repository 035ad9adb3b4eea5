//! Directory sources in a bucket (LeRobot datasets): the objects under a source's
//! prefix grouped into datasets by their marker file, each known to the next
//! rebuild by its objects' keys and entity tags, and fetched whole to a local
//! folder (its files at their relative paths) only when it is new.

use crate::config::is_url;
use crate::error::{FieldError, ServiceError};
use raid_schemas::KnownFile;
use raid_store::remote::{fetch_remote, list_remote, RemoteObject};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use url::Url;

/// One dataset under a bucket prefix: its root and every object under it.
pub(crate) struct RemoteDataset {
    /// `s3://bucket/prefix/name/`, the folder that holds the marker.
    pub(crate) url: Url,
    /// Its objects, sorted by key.
    pub(crate) objects: Vec<RemoteObject>,
}

impl RemoteDataset {
    /// The dataset's last path segment (its folder's name, which is its default
    /// dataset name once fetched).
    fn name(&self) -> &str {
        self.url
            .path_segments()
            .and_then(|mut s| s.rfind(|p| !p.is_empty()))
            .unwrap_or("dataset")
    }

    /// The dataset as the next rebuild will know it: its URL, its total size, its
    /// newest object's time, and a tag over every object's key, size and entity tag
    /// (an object added, removed or rewritten changes it).
    pub(crate) fn known(&self) -> KnownFile {
        let mut h = Sha256::new();
        for o in &self.objects {
            h.update(o.key().as_bytes());
            h.update([0]);
            h.update(o.size.to_le_bytes());
            h.update(o.e_tag.as_deref().unwrap_or_default().as_bytes());
            h.update([0]);
        }
        KnownFile {
            path: self.url.to_string(),
            bytes: self.objects.iter().map(|o| o.size).sum(),
            mtime_ns: self
                .objects
                .iter()
                .filter_map(|o| o.last_modified.timestamp_nanos_opt())
                .max()
                .map_or(0, i128::from),
            ctime_ns: 0,
            inode: 0,
            etag: Some(hex::encode(h.finalize())),
        }
    }

    /// Fetches every object into `dir/NAME/`, at its path relative to the dataset's
    /// root; the folder a reader of the dataset opens.
    pub(crate) async fn fetch_into(&self, dir: &Path) -> Result<PathBuf, ServiceError> {
        let root = dir.join(self.name());
        let prefix = self.url.path().trim_start_matches('/');
        for o in &self.objects {
            let rel = o.key().strip_prefix(prefix).unwrap_or(o.key());
            let to = root.join(rel);
            if let Some(parent) = to.parent() {
                std::fs::create_dir_all(parent).map_err(|error| ServiceError::Io {
                    what: parent.display().to_string(),
                    error,
                })?;
            }
            fetch_remote(o, &to).await?;
        }
        Ok(root)
    }
}

/// The datasets under the bucket prefix `pattern`: each folder holding `marker`,
/// with every object under it (a dataset inside another's folder is its own).
/// A pattern with glob characters, or one under which no marker is, is an error
/// naming it.
pub(crate) async fn remote_datasets(
    pattern: &str,
    marker: &str,
) -> Result<Vec<RemoteDataset>, ServiceError> {
    let bad = |why: &str| {
        ServiceError::from(FieldError::new(
            format!("source path `{pattern}`"),
            why.to_string(),
        ))
    };
    debug_assert!(is_url(pattern));
    if pattern.contains(['*', '?', '[']) {
        return Err(bad(
            "a dataset source in a bucket is a prefix holding datasets, not a glob",
        ));
    }
    let mut url = Url::parse(pattern).map_err(|e| bad(&e.to_string()))?;
    if !url.path().ends_with('/') {
        url.set_path(&format!("{}/", url.path()));
    }
    let objects = list_remote(&url).await?;
    let datasets = group(&url, objects, marker);
    if datasets.is_empty() {
        return Err(bad(&format!(
            "no dataset under this prefix (no object ends in `{marker}`)"
        )));
    }
    Ok(datasets)
}

/// `objects` (under `base`) grouped into datasets: a root for each key ending in
/// `/marker`, each object given to the deepest root above it; objects under no
/// root are not a dataset's.
fn group(base: &Url, objects: Vec<RemoteObject>, marker: &str) -> Vec<RemoteDataset> {
    let suffix = format!("/{marker}");
    let mut roots: Vec<String> = objects
        .iter()
        .filter_map(|o| o.key().strip_suffix(&suffix).map(|r| format!("{r}/")))
        .collect();
    roots.sort();
    let mut datasets: Vec<RemoteDataset> = roots
        .iter()
        .map(|r| {
            let mut url = base.clone();
            url.set_path(&format!("/{r}"));
            RemoteDataset {
                url,
                objects: Vec::new(),
            }
        })
        .collect();
    for o in objects {
        let owner = roots
            .iter()
            .enumerate()
            .filter(|(_, r)| o.key().starts_with(r.as_str()))
            .max_by_key(|(_, r)| r.len());
        if let Some((i, _)) = owner {
            datasets[i].objects.push(o);
        }
    }
    datasets
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(key: &str, tag: &str) -> RemoteObject {
        RemoteObject {
            url: Url::parse(&format!("s3://b/{key}")).unwrap(),
            size: 3,
            last_modified: chrono::DateTime::from_timestamp(1_700_000_000, 0).unwrap(),
            e_tag: Some(tag.into()),
        }
    }

    #[test]
    fn objects_group_into_the_datasets_their_markers_root() {
        let base = Url::parse("s3://b/lerobot/").unwrap();
        let keys = [
            "lerobot/a/meta/info.json",
            "lerobot/a/data/chunk-000/file-000.parquet",
            "lerobot/a2/meta/info.json",
            "lerobot/a2/videos/x.mp4",
            "lerobot/notes.txt",
        ];
        let objects = keys.iter().map(|k| object(k, "t")).collect();
        let ds = group(&base, objects, "meta/info.json");
        let names: Vec<(&str, usize)> = ds.iter().map(|d| (d.name(), d.objects.len())).collect();
        assert_eq!(names, [("a", 2), ("a2", 2)]);
        assert_eq!(ds[0].url.as_str(), "s3://b/lerobot/a/");
    }

    #[test]
    fn a_dataset_is_known_by_every_object_in_it() {
        let ds = |tag: &str| RemoteDataset {
            url: Url::parse("s3://b/lerobot/a/").unwrap(),
            objects: vec![
                object("lerobot/a/meta/info.json", "t"),
                object("lerobot/a/x", tag),
            ],
        };
        assert_eq!(ds("1").known(), ds("1").known());
        assert_ne!(
            ds("1").known(),
            ds("2").known(),
            "an object rewritten is a new dataset"
        );
    }
}
