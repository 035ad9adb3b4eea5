//! Small named objects beside the tables (encoder descriptions, manifests), read
//! and written through the same object store as the tables.

use crate::error::StoreError;
use crate::location::Store;
use deltalake::logstore::store_for;
use deltalake::ObjectStore;
use futures::{StreamExt, TryStreamExt};
use object_store::path::Path as ObjectPath;
use object_store::{ObjectStoreExt, PutMode, PutOptions, PutPayload};
use std::sync::Arc;

impl Store {
    /// The object store scoped to the root (`store_for` prefixes the URL's path).
    fn objects(&self) -> Result<Arc<dyn ObjectStore>, StoreError> {
        store_for(self.root(), self.storage_options().clone())
            .map_err(|e| StoreError::delta("objects", e))
    }

    /// `rel` (slash-separated, empty parts ignored) as an object path.
    pub(crate) fn object_path(rel: &str) -> ObjectPath {
        rel.split('/')
            .filter(|p| !p.is_empty())
            .fold(ObjectPath::default(), |p, part| p.join(part))
    }

    /// Writes `bytes` at `rel` unless an object is already there. Returns `false`
    /// when it existed (its content is left untouched).
    pub async fn put_if_absent(&self, rel: &str, bytes: Vec<u8>) -> Result<bool, StoreError> {
        let store = self.objects()?;
        let path = Self::object_path(rel);
        let opts = PutOptions {
            mode: PutMode::Create,
            ..Default::default()
        };
        let payload = PutPayload::from(bytes);
        match store.put_opts(&path, payload.clone(), opts).await {
            Ok(_) => Ok(true),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(false),
            // Stores without conditional writes: check, then write. Objects written
            // this way are content-addressed, so a lost race writes the same bytes.
            Err(object_store::Error::NotImplemented { .. }) => match store.head(&path).await {
                Ok(_) => Ok(false),
                Err(object_store::Error::NotFound { .. }) => {
                    store.put(&path, payload).await.map_err(StoreError::from)?;
                    Ok(true)
                }
                Err(e) => Err(StoreError::from(e)),
            },
            Err(e) => Err(StoreError::from(e)),
        }
    }

    /// Writes `bytes` at `rel`, replacing any object there (for derived summaries
    /// that are rewritten as they grow, never for snapshots or manifests).
    pub async fn put_object(&self, rel: &str, bytes: Vec<u8>) -> Result<(), StoreError> {
        let store = self.objects()?;
        store
            .put(&Self::object_path(rel), PutPayload::from(bytes))
            .await
            .map_err(StoreError::from)?;
        Ok(())
    }

    /// Reads the object at `rel`; `Ok(None)` when there is none.
    pub async fn get_object(&self, rel: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let store = self.objects()?;
        let path = Self::object_path(rel);
        match store.get(&path).await {
            Ok(r) => Ok(Some(r.bytes().await.map_err(StoreError::from)?.to_vec())),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(StoreError::from(e)),
        }
    }

    /// Whether there is an object at `rel` (one metadata request, no read).
    pub async fn object_exists(&self, rel: &str) -> Result<bool, StoreError> {
        match self.objects()?.head(&Self::object_path(rel)).await {
            Ok(_) => Ok(true),
            Err(object_store::Error::NotFound { .. }) => Ok(false),
            Err(e) => Err(StoreError::from(e)),
        }
    }

    /// Names (relative to `dir`) of the objects directly under folder `dir`, sorted.
    pub async fn list_objects(&self, dir: &str) -> Result<Vec<String>, StoreError> {
        let listed = self.list_level(dir).await?;
        let mut names: Vec<String> = listed
            .objects
            .into_iter()
            .filter_map(|m| m.location.filename().map(str::to_string))
            .collect();
        names.sort();
        Ok(names)
    }
}

/// What [`Store::publish_files`] does with a file already in the folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IfFileExists {
    /// Keep it and go on: the folder is content-addressed, so the file holds the
    /// same bytes (left by a writer that crashed before its manifest).
    Keep,
    /// Stop before the manifest: the folder is meant to be new, so another writer
    /// owns it.
    Refuse,
}

/// What [`Store::publish_files`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PublishOutcome {
    /// Every file is in and the manifest was written: the folder is published.
    Published,
    /// Every file is in, but a manifest was already there (left as it was).
    AlreadyPublished,
    /// ([`IfFileExists::Refuse`]) This file (path relative to the root) was already
    /// there; nothing after it was written, the manifest neither.
    FileExists(String),
}

impl Store {
    /// Publishes folder `dir`: writes each of `files` (name, bytes) put-if-absent,
    /// in order, then the manifest `manifest_name` put-if-absent, last. The manifest
    /// bytes are made by `manifest` only once the files are in.
    pub async fn publish_files(
        &self,
        dir: &str,
        files: Vec<(&str, Vec<u8>)>,
        manifest_name: &str,
        if_exists: IfFileExists,
        manifest: impl FnOnce() -> Vec<u8>,
    ) -> Result<PublishOutcome, StoreError> {
        for (name, bytes) in files {
            let path = format!("{dir}/{name}");
            if !self.put_if_absent(&path, bytes).await? && if_exists == IfFileExists::Refuse {
                return Ok(PublishOutcome::FileExists(path));
            }
        }
        // The manifest is the commit point: a reader treats a folder without one as
        // unpublished, so a crash before this line leaves nothing visible, and no
        // reader ever sees a manifest whose files are not all there.
        let created = self
            .put_if_absent(&format!("{dir}/{manifest_name}"), manifest())
            .await?;
        Ok(if created {
            PublishOutcome::Published
        } else {
            PublishOutcome::AlreadyPublished
        })
    }
}

impl Store {
    /// One level of `dir`: its objects and its sub-folders.
    async fn list_level(&self, dir: &str) -> Result<object_store::ListResult, StoreError> {
        self.objects()?
            .list_with_delimiter(Some(&Self::object_path(dir)))
            .await
            .map_err(StoreError::from)
    }

    /// Names of the folders directly under `dir`, sorted.
    pub async fn list_dirs(&self, dir: &str) -> Result<Vec<String>, StoreError> {
        let listed = self.list_level(dir).await?;
        let mut names: Vec<String> = listed
            .common_prefixes
            .into_iter()
            .filter_map(|p| p.filename().map(str::to_string))
            .collect();
        names.sort();
        Ok(names)
    }

    /// Every object under `dir` (recursively): path relative to the store root,
    /// size and last-modified time, sorted by path.
    pub async fn list_tree(&self, dir: &str) -> Result<Vec<ObjectInfo>, StoreError> {
        let store = self.objects()?;
        let path = Self::object_path(dir);
        let mut out: Vec<ObjectInfo> = store
            .list(Some(&path))
            .map(|r| {
                r.map(|m| ObjectInfo {
                    path: m.location.to_string(),
                    size: m.size,
                    modified: m.last_modified,
                })
            })
            .try_collect()
            .await
            .map_err(StoreError::from)?;
        out.sort_by(|a, b| a.path.cmp(&b.path));
        Ok(out)
    }

    /// Deletes the object at `rel` (no error when it is already gone).
    pub async fn delete_object(&self, rel: &str) -> Result<(), StoreError> {
        let store = self.objects()?;
        match store.delete(&Self::object_path(rel)).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(e) => Err(StoreError::from(e)),
        }
    }
}

/// One object found by [`Store::list_tree`].
#[derive(Debug, Clone)]
pub struct ObjectInfo {
    /// Path relative to the store root.
    pub path: String,
    /// Size in bytes.
    pub size: u64,
    /// Last modification time.
    pub modified: chrono::DateTime<chrono::Utc>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn objects_round_trip_and_are_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        assert_eq!(store.get_object("encoders/a.json").await.unwrap(), None);
        assert!(store.list_objects("encoders").await.unwrap().is_empty());
        assert!(store
            .put_if_absent("encoders/a.json", b"one".to_vec())
            .await
            .unwrap());
        assert!(!store
            .put_if_absent("encoders/a.json", b"two".to_vec())
            .await
            .unwrap());
        assert_eq!(
            store.get_object("encoders/a.json").await.unwrap().unwrap(),
            b"one"
        );
        assert!(dir.path().join("encoders/a.json").is_file());
        assert_eq!(store.list_objects("encoders").await.unwrap(), ["a.json"]);
    }

    #[tokio::test]
    async fn published_folders_get_their_manifest_last_and_only_once() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let files = || vec![("a.bin", b"a".to_vec()), ("b.bin", b"b".to_vec())];
        let publish = |if_exists, manifest: &'static [u8]| {
            store.publish_files("runs/r1", files(), "manifest.json", if_exists, move || {
                manifest.to_vec()
            })
        };
        assert_eq!(
            publish(IfFileExists::Refuse, b"first").await.unwrap(),
            PublishOutcome::Published
        );
        assert_eq!(
            store.list_objects("runs/r1").await.unwrap(),
            ["a.bin", "b.bin", "manifest.json"]
        );
        // A content-addressed folder goes over files already there, and a manifest
        // already there is kept.
        assert_eq!(
            publish(IfFileExists::Keep, b"second").await.unwrap(),
            PublishOutcome::AlreadyPublished
        );
        assert_eq!(
            store
                .get_object("runs/r1/manifest.json")
                .await
                .unwrap()
                .unwrap(),
            b"first"
        );
        // A folder meant to be new stops at the first file already there, and
        // never makes its manifest.
        store
            .put_if_absent("runs/r2/a.bin", b"x".to_vec())
            .await
            .unwrap();
        let outcome = store
            .publish_files(
                "runs/r2",
                files(),
                "manifest.json",
                IfFileExists::Refuse,
                || panic!("manifest made although a file was already there"),
            )
            .await
            .unwrap();
        assert_eq!(outcome, PublishOutcome::FileExists("runs/r2/a.bin".into()));
        assert_eq!(store.list_objects("runs/r2").await.unwrap(), ["a.bin"]);
    }
}
