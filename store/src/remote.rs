//! Objects outside any store: the source files that land under a bucket prefix,
//! listed with their size, modification time and entity tag, and fetched to local
//! files for the readers (HDF5 and MCAP are read from files). Endpoint and
//! credentials come from the same AWS environment variables as an `s3://` store.

use crate::error::StoreError;
use crate::location::{register_s3, Store};
use chrono::{DateTime, Utc};
use deltalake::logstore::store_for;
use deltalake::ObjectStore;
use futures::{StreamExt, TryStreamExt};
use object_store::path::Path as ObjectPath;
use object_store::GetOptions;
use std::collections::HashMap;
use std::io::Write;
use std::sync::Arc;
use url::Url;

/// One object under a listed prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemoteObject {
    /// Its URL, e.g. `s3://bucket/demos/a.hdf5`.
    pub url: Url,
    /// Size in bytes.
    pub size: u64,
    /// Last modification time.
    pub last_modified: DateTime<Utc>,
    /// Entity tag, where the store gives one.
    pub e_tag: Option<String>,
}

impl RemoteObject {
    /// The object's key in its bucket.
    pub fn key(&self) -> &str {
        self.url.path().trim_start_matches('/')
    }
}

/// The bucket of `url` as an object store, and the key `url` names in it.
fn bucket_of(url: &Url) -> Result<(Arc<dyn ObjectStore>, ObjectPath), StoreError> {
    let bad = |reason: &str| StoreError::Location {
        location: url.to_string(),
        reason: reason.to_string(),
    };
    match url.scheme() {
        "s3" | "s3a" => register_s3(),
        other => return Err(bad(&format!("unsupported scheme `{other}` (use s3://)"))),
    }
    let bucket = url.host_str().ok_or_else(|| bad("no bucket"))?;
    let root = Url::parse(&format!("{}://{bucket}/", url.scheme())).map_err(|error| {
        StoreError::LocationUrl {
            location: url.to_string(),
            error,
        }
    })?;
    let store = store_for(&root, HashMap::<String, String>::new())
        .map_err(|e| StoreError::delta("remote objects", e))?;
    Ok((store, Store::object_path(url.path())))
}

/// Every object under the prefix `url` (whole path segments: `s3://b/demos` lists
/// `demos/...`, not `demos2/...`), sorted by key.
pub async fn list_remote(url: &Url) -> Result<Vec<RemoteObject>, StoreError> {
    let (store, prefix) = bucket_of(url)?;
    let scheme = url.scheme();
    let bucket = url.host_str().unwrap_or_default();
    let mut out: Vec<RemoteObject> = store
        .list((!prefix.as_ref().is_empty()).then_some(&prefix))
        .map(|r| {
            let m = r?;
            let url = Url::parse(&format!("{scheme}://{bucket}/{}", m.location))
                .expect("an object path is a valid URL path");
            Ok(RemoteObject {
                url,
                size: m.size,
                last_modified: m.last_modified,
                e_tag: m.e_tag,
            })
        })
        .try_collect()
        .await
        .map_err(|error: object_store::Error| StoreError::RemoteList {
            url: url.to_string(),
            error: Box::new(error),
        })?;
    out.sort_by(|a, b| a.url.as_str().cmp(b.url.as_str()));
    Ok(out)
}

/// Copies `object` into the local file `to`, streaming. The read is conditional on
/// the listed entity tag, so the bytes are those of the version that was listed: an
/// object rewritten since is an error, and the next listing sees the new version.
pub async fn fetch_remote(object: &RemoteObject, to: &std::path::Path) -> Result<(), StoreError> {
    let url = &object.url;
    let fetch = |error| StoreError::RemoteFetch {
        url: url.to_string(),
        error: Box::new(error),
    };
    let file_err = |error| StoreError::RemoteFile {
        url: url.to_string(),
        path: to.to_path_buf(),
        error,
    };
    let (store, key) = bucket_of(url)?;
    let opts = GetOptions {
        if_match: object.e_tag.clone(),
        ..Default::default()
    };
    let mut stream = store
        .get_opts(&key, opts)
        .await
        .map_err(fetch)?
        .into_stream();
    let mut file = std::fs::File::create(to).map_err(file_err)?;
    let mut written = 0u64;
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(fetch)?;
        file.write_all(&chunk).map_err(file_err)?;
        written += chunk.len() as u64;
    }
    if written != object.size {
        return Err(StoreError::RemoteSize {
            url: url.to_string(),
            written,
            listed: object.size,
        });
    }
    file.sync_all().map_err(file_err)
}
