//! Folders that users' commands write at paths the user names (`export lerobot
//! --out`): checked as any user-named output ([`crate::user_file::output_path`]),
//! written into a hidden staging folder beside the target, and renamed into place
//! at the end, so a reader sees the whole folder or none of it.
//!
//! A staging folder is removed when its writer fails, drops it, or is stopped by
//! a terminating signal ([`crate::cleanup`]). A writer killed outright (`kill -9`)
//! cannot clean up: each staging folder has a lock file beside it, locked for as
//! long as its writer lives, and the next writer of a folder in the same place
//! removes every staging folder whose lock it can take (its writer is gone).

use crate::cleanup::Pending;
use crate::error::StoreError;
use crate::user_file::output_path;
use crate::Store;
use std::path::{Path, PathBuf};

/// What every staging folder's name holds after `.<target name>`.
const STAGING: &str = ".raidstore-staging.";
/// The suffix of a staging folder's lock file (beside it, same name plus this).
const LOCK: &str = ".lock";

/// A folder being written at a user-named path.
#[derive(Debug)]
pub struct StagedDir {
    /// The target, resolved.
    target: PathBuf,
    /// The target as the user named it, for messages.
    shown: PathBuf,
    /// The staging folder.
    tmp: PathBuf,
    /// The lock file, held while this writer lives.
    lock: (std::fs::File, PathBuf),
    committed: bool,
    _pending: [Pending; 2],
}

impl StagedDir {
    /// Checks `out` (refused inside the store, when it is a file, or when it is a
    /// folder that holds anything; a link is followed), removes the staging
    /// folders that dead writers left beside it, and creates this writer's.
    pub fn begin(store: &Store, out: &Path) -> Result<StagedDir, StoreError> {
        let target = output_path(store, out)?;
        let io = |path: &Path, error| StoreError::OutputFile {
            path: path.to_path_buf(),
            error,
        };
        match std::fs::metadata(&target) {
            Ok(m) if m.is_dir() => {
                let mut entries = std::fs::read_dir(&target).map_err(|e| io(out, e))?;
                if entries.next().is_some() {
                    return Err(StoreError::OutputNotEmpty {
                        path: out.to_path_buf(),
                    });
                }
            }
            Ok(_) => {
                return Err(StoreError::OutputNotAFolder {
                    path: out.to_path_buf(),
                })
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io(out, e)),
        }
        let parent = target.parent().unwrap_or(Path::new("/")).to_path_buf();
        std::fs::create_dir_all(&parent).map_err(|e| io(out, e))?;
        let name = target.file_name().unwrap_or_default().to_string_lossy();
        let prefix = format!(".{name}{STAGING}");
        remove_abandoned(&parent, &prefix);
        // Locked under a name the search for abandoned folders passes over, then
        // renamed: a search between the two would take a new lock for a dead one's.
        let lock = tempfile::Builder::new()
            .prefix(&prefix)
            .suffix(&format!("{LOCK}.new"))
            .make_in(&parent, |p| {
                let f = std::fs::OpenOptions::new()
                    .read(true)
                    .write(true)
                    .create_new(true)
                    .open(p)?;
                f.lock()?;
                Ok(f)
            })
            .map_err(|e| io(out, e))?;
        let (file, new_lock) = lock.into_parts();
        let new_lock = new_lock.keep().map_err(|e| io(out, e.error))?;
        let lock_path = new_lock.with_extension("");
        if let Err(e) = std::fs::rename(&new_lock, &lock_path) {
            let _ = std::fs::remove_file(&new_lock);
            return Err(io(out, e));
        }
        let tmp = staging_of(&lock_path);
        let pending = [Pending::register(&tmp), Pending::register(&lock_path)];
        if let Err(e) = std::fs::create_dir(&tmp) {
            let _ = std::fs::remove_file(&lock_path);
            return Err(io(out, e));
        }
        Ok(StagedDir {
            target,
            shown: out.to_path_buf(),
            tmp,
            lock: (file, lock_path),
            committed: false,
            _pending: pending,
        })
    }

    /// The folder to write into.
    pub fn dir(&self) -> &Path {
        &self.tmp
    }

    /// `path` (under [`StagedDir::dir`]) as it will be once committed, under the
    /// target as the user named it: what messages should name.
    pub fn shown(&self, path: &Path) -> PathBuf {
        match path.strip_prefix(&self.tmp) {
            Ok(rest) => self.shown.join(rest),
            Err(_) => path.to_path_buf(),
        }
    }

    /// Renames the written folder onto the target (replacing the empty folder
    /// there); returns the target's resolved path.
    pub fn commit(mut self) -> Result<PathBuf, StoreError> {
        let failed = |error| StoreError::OutputFile {
            path: self.shown.clone(),
            error,
        };
        if self.target.is_dir() {
            // Only an empty folder gets here (checked in `begin`); one filled since
            // makes this fail, and the write with it.
            std::fs::remove_dir(&self.target).map_err(failed)?;
        }
        std::fs::rename(&self.tmp, &self.target).map_err(failed)?;
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for StagedDir {
    /// A writer that did not commit removes what it wrote; either way its lock
    /// file goes.
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
        let _ = std::fs::remove_file(&self.lock.1);
    }
}

/// The staging folder whose lock file is `lock`.
fn staging_of(lock: &Path) -> PathBuf {
    let name = lock.file_name().unwrap_or_default().to_string_lossy();
    lock.with_file_name(name.strip_suffix(LOCK).unwrap_or(&name))
}

/// Removes the staging folders (named `prefix…`) in `parent` whose writers are
/// gone: their lock files are not locked.
fn remove_abandoned(parent: &Path, prefix: &str) {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !(name.starts_with(prefix) && name.ends_with(LOCK)) {
            continue;
        }
        let lock = entry.path();
        let Ok(file) = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&lock)
        else {
            continue;
        };
        if file.try_lock().is_ok() {
            let staging = staging_of(&lock);
            tracing::info!(
                "removing {}, left by an interrupted writer",
                staging.display()
            );
            let _ = std::fs::remove_dir_all(&staging);
            let _ = std::fs::remove_file(&lock);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn store(dir: &Path) -> Store {
        Store::open(&dir.join("store").display().to_string()).unwrap()
    }

    /// The names in `dir`, sorted.
    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_folder_appears_whole_or_not_at_all() {
        let root = tempfile::tempdir().unwrap();
        let store = store(root.path());
        let out = root.path().join("a/ds");
        let s = StagedDir::begin(&store, &out).unwrap();
        std::fs::write(s.dir().join("x"), b"1").unwrap();
        assert!(!out.exists());
        assert_eq!(s.shown(&s.dir().join("x")), out.join("x"));
        s.commit().unwrap();
        assert_eq!(std::fs::read(out.join("x")).unwrap(), b"1");
        assert_eq!(names(&root.path().join("a")), ["ds"], "no lock file left");
        let err = StagedDir::begin(&store, &out).unwrap_err().to_string();
        assert!(err.contains("exists and is not empty"), "{err}");
        let file = root.path().join("a/ds/x");
        let err = StagedDir::begin(&store, &file).unwrap_err().to_string();
        assert!(err.contains("is a file, not a folder"), "{err}");
        // An abandoned write leaves nothing.
        let other = root.path().join("b");
        std::fs::create_dir(&other).unwrap();
        let s = StagedDir::begin(&store, &other).unwrap();
        drop(s);
        assert_eq!(names(root.path()), ["a", "b", "store"]);
    }

    #[test]
    fn a_link_to_an_empty_folder_is_followed_and_the_link_kept() {
        let root = tempfile::tempdir().unwrap();
        let store = store(root.path());
        let real = root.path().join("real");
        std::fs::create_dir(&real).unwrap();
        let link = root.path().join("link");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let s = StagedDir::begin(&store, &link).unwrap();
        std::fs::write(s.dir().join("x"), b"1").unwrap();
        s.commit().unwrap();
        assert_eq!(std::fs::read(real.join("x")).unwrap(), b"1");
        assert!(link.symlink_metadata().unwrap().file_type().is_symlink());
    }

    #[test]
    fn a_dead_writers_staging_folder_is_removed_and_a_live_ones_kept() {
        let root = tempfile::tempdir().unwrap();
        let store = store(root.path());
        let out = root.path().join("ds");
        // A writer killed outright: its folder and its lock file, unlocked.
        let dead = root.path().join(format!(".ds{STAGING}dead"));
        std::fs::create_dir(&dead).unwrap();
        std::fs::write(dead.join("half.parquet"), b"x").unwrap();
        std::fs::write(root.path().join(format!(".ds{STAGING}dead{LOCK}")), b"").unwrap();
        let live = StagedDir::begin(&store, &out).unwrap();
        assert!(!dead.exists());
        assert_eq!(names(root.path()).len(), 3, "{:?}", names(root.path()));
        // A second writer of the same folder leaves the first one's alone.
        let second = StagedDir::begin(&store, &out).unwrap();
        assert!(live.dir().is_dir() && second.dir().is_dir());
        drop((live, second));
        assert_eq!(names(root.path()), ["store"]);
    }

    #[test]
    fn a_missing_folder_then_dotdot_into_the_store_is_refused() {
        let root = tempfile::tempdir().unwrap();
        let store = store(root.path());
        std::fs::create_dir_all(root.path().join("store/tables")).unwrap();
        let sneaky = root.path().join("nosuch/../store/tables/evil");
        let err = StagedDir::begin(&store, &sneaky).unwrap_err().to_string();
        assert!(err.contains("inside the store"), "{err}");
        assert!(!root.path().join("nosuch").exists());
        assert_eq!(
            names(&root.path().join("store/tables")),
            Vec::<String>::new()
        );
    }
}
