//! Opening a store root: a local path or an `s3://` URL behave the same.

use crate::error::StoreError;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, Once};
use url::Url;

/// Default store location when neither `--store` nor `RAIDSTORE_STORE` is given.
pub const DEFAULT_STORE: &str = "./raidstore-data";

/// A store root. Cheap to clone; clones share the table handles it keeps.
#[derive(Debug, Clone)]
pub struct Store {
    root: Url,
    options: HashMap<String, String>,
    /// Tables this handle has read or written, kept so the next use reads only the
    /// commits made since: re-reading the whole log per commit makes long runs
    /// quadratic, and per session makes every stage of a rebuild pay a full replay.
    pub(crate) tables: Arc<Mutex<HashMap<String, deltalake::DeltaTable>>>,
}

static REGISTER_S3: Once = Once::new();

/// Makes `s3://` URLs openable by the table and object layers (once a process).
pub(crate) fn register_s3() {
    REGISTER_S3.call_once(|| deltalake::aws::register_handlers(None));
}

impl Store {
    /// Opens the store at `location`: a filesystem path (created if missing) or
    /// `s3://bucket/prefix`. S3 endpoint and credentials come from the usual AWS
    /// environment variables (`AWS_ENDPOINT_URL`, `AWS_ACCESS_KEY_ID`, ...).
    pub fn open(location: &str) -> Result<Store, StoreError> {
        let bad = |reason: String| StoreError::Location {
            location: location.to_string(),
            reason,
        };
        let root = if location.contains("://") {
            let mut url = Url::parse(location).map_err(|error| StoreError::LocationUrl {
                location: location.to_string(),
                error,
            })?;
            match url.scheme() {
                "s3" | "s3a" => register_s3(),
                "file" | "memory" => {}
                other => {
                    return Err(bad(format!(
                        "unsupported scheme `{other}` (use a path or s3://)"
                    )))
                }
            }
            if !url.path().ends_with('/') {
                let p = format!("{}/", url.path());
                url.set_path(&p);
            }
            url
        } else {
            let path_err = |error| StoreError::LocationPath {
                location: location.to_string(),
                error,
            };
            let given = std::path::absolute(location).map_err(path_err)?;
            check_local_path(location, &given)?;
            std::fs::create_dir_all(location).map_err(path_err)?;
            let abs = std::fs::canonicalize(location).map_err(path_err)?;
            check_local_path(location, &abs)?;
            Url::from_directory_path(&abs).map_err(|_| bad("not an absolute path".into()))?
        };
        Ok(Store {
            root,
            options: HashMap::new(),
            tables: Arc::default(),
        })
    }

    /// The root URL (always ends with `/`).
    pub fn root(&self) -> &Url {
        &self.root
    }

    /// Storage options passed to every Delta table (empty: the environment decides).
    pub fn storage_options(&self) -> &HashMap<String, String> {
        &self.options
    }

    /// URL of a path relative to the root.
    pub fn url_of(&self, rel: &str) -> Url {
        self.root
            .join(rel)
            .expect("relative store path is a valid URL")
    }
}

/// Refuses a local store path the table layer would not address as it is. A local
/// path is a path, never URL-encoded text, but object_store turns a file URL into an
/// object path by percent-decoding it and then reads `%XX` in the result as an
/// escape once more, so `p%41/` would be written as `p%41/` and read as `pA/`.
fn check_local_path(location: &str, abs: &std::path::Path) -> Result<(), StoreError> {
    let text = abs.to_str().ok_or_else(|| StoreError::PathNotUtf8 {
        location: location.to_string(),
    })?;
    if text.contains('%') {
        return Err(StoreError::PercentInPath {
            location: location.to_string(),
            path: text.to_string(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn local_path_becomes_directory_url() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("nested/store");
        let s = Store::open(p.to_str().unwrap()).unwrap();
        assert_eq!(s.root().scheme(), "file");
        assert!(s.root().path().ends_with("nested/store/"));
        assert!(p.is_dir());
        assert!(s
            .url_of("tables/steps")
            .path()
            .ends_with("store/tables/steps"));
    }

    #[test]
    fn s3_url_keeps_prefix() {
        let s = Store::open("s3://bucket/some/prefix").unwrap();
        assert_eq!(
            s.url_of("tables/episodes").as_str(),
            "s3://bucket/some/prefix/tables/episodes"
        );
    }

    #[test]
    fn percent_in_a_local_path_is_refused_before_anything_is_written() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["p%41", "a%20b"] {
            let p = dir.path().join(name).join("store");
            let err = Store::open(p.to_str().unwrap()).unwrap_err().to_string();
            assert!(err.contains("`%` in a local store path"), "{err}");
            assert!(
                !dir.path().join(name).exists(),
                "nothing created for {name}"
            );
        }
        let spaced = dir.path().join("with space/store");
        assert!(Store::open(spaced.to_str().unwrap()).is_ok());
    }

    #[test]
    fn unknown_scheme_is_refused() {
        let err = Store::open("ftp://x/y").unwrap_err().to_string();
        assert!(err.contains("unsupported scheme `ftp`"), "{err}");
    }
}
