//! Files that users' commands write at paths the user names (`sql --output`, `bank
//! export --out`, `synth --out`, `sim collect --hdf5-out`): the one guard they all
//! go through. A path inside the store is refused (resolved through symbolic links
//! and `..`, and a hard link to a store file too), and a file is written to a
//! temporary name beside its target and renamed into place, so the target is never
//! truncated in place and a failed write leaves it as it was.

use crate::error::StoreError;
use crate::Store;
use std::collections::HashSet;
use std::io::Write;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Mode of a file this guard creates where no file was (the usual umask's result).
const NEW_FILE_MODE: u32 = 0o644;

/// Refuses `path` as a place for a command to write when it lies inside the store
/// root: `--output <store>/tables/episodes/_delta_log/…json` would overwrite a
/// table. Paths are compared resolved (symbolic links, `..`); a path that does not
/// exist yet is resolved through its nearest existing ancestor. An existing file
/// with other hard links is refused when one of them is a file of the store. A
/// store with no local root (`s3://`, `memory://`) has nothing to protect.
pub fn check_output_path(store: &Store, path: &Path) -> Result<(), StoreError> {
    let Some(root) = local_root(store) else {
        return Ok(());
    };
    let refused = || StoreError::OutputInStore {
        path: path.to_path_buf(),
        store: root.display().to_string(),
    };
    let resolved = resolve(path);
    if resolved.starts_with(&root) {
        return Err(refused());
    }
    match std::fs::metadata(&resolved) {
        Ok(m) if m.is_file() && m.nlink() > 1 && holds_inode(&root, m.dev(), m.ino()) => {
            Err(refused())
        }
        _ => Ok(()),
    }
}

/// The store's local root, canonicalised, if it has one.
fn local_root(store: &Store) -> Option<PathBuf> {
    let root = store.root();
    if root.scheme() != "file" {
        return None;
    }
    let path = root.to_file_path().ok()?;
    Some(std::fs::canonicalize(&path).unwrap_or(path))
}

/// Whether a file under `root` is the inode `(dev, ino)`: a hard link's other names
/// cannot be listed, so the store's files are searched for it (only for a target
/// that has other links, which is rare).
fn holds_inode(root: &Path, dev: u64, ino: u64) -> bool {
    let mut seen = HashSet::new();
    let mut dirs = vec![root.to_path_buf()];
    while let Some(dir) = dirs.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for entry in entries.flatten() {
            let Ok(m) = entry.path().symlink_metadata() else {
                continue;
            };
            if m.is_dir() && seen.insert((m.dev(), m.ino())) {
                dirs.push(entry.path());
            } else if m.is_file() && m.dev() == dev && m.ino() == ino {
                return true;
            }
        }
    }
    false
}

/// `path` made absolute with every existing part canonicalised: the nearest
/// ancestor that exists (after following a dangling link, which opening the file
/// would follow too) plus the components below it.
fn resolve(path: &Path) -> PathBuf {
    let absolute = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut here = absolute.clone();
    let mut below = Vec::new();
    for _ in 0..64 {
        if let Ok(c) = std::fs::canonicalize(&here) {
            return below.iter().rev().fold(c, |p, name| p.join(name));
        }
        if let Ok(target) = std::fs::read_link(&here) {
            here = here.parent().map_or(target.clone(), |p| p.join(&target));
            continue;
        }
        match (here.parent(), here.file_name()) {
            (Some(parent), Some(name)) => {
                below.push(name.to_os_string());
                here = parent.to_path_buf();
            }
            _ => break,
        }
    }
    absolute
}

/// A file being written at a user-named path: checked by [`check_output_path`],
/// written under a temporary name in the target's folder, and renamed onto the
/// target by [`UserFile::commit`]. Dropped uncommitted, it leaves nothing behind.
pub struct UserFile {
    target: PathBuf,
    tmp: tempfile::NamedTempFile,
}

impl UserFile {
    /// Checks `path` against the store and opens its temporary file.
    pub fn create(store: &Store, path: &Path) -> Result<Self, StoreError> {
        check_output_path(store, path)?;
        let failed = |source| StoreError::OutputFile {
            path: path.to_path_buf(),
            source,
        };
        // The target's folder, where a link points to: a rename replaces the link
        // itself, so write beside what it names.
        let target = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        let dir = target
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if !dir.is_dir() {
            return Err(failed(std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("its folder {} does not exist", dir.display()),
            )));
        }
        let name = target.file_name().unwrap_or_default().to_string_lossy();
        let mode = std::fs::metadata(&target).map_or(NEW_FILE_MODE, |m| m.mode() & 0o7777);
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".partial")
            .permissions(std::fs::Permissions::from_mode(mode))
            .tempfile_in(dir)
            .map_err(failed)?;
        Ok(Self { target, tmp })
    }

    /// Syncs the written bytes and renames them onto the target.
    pub fn commit(self) -> Result<(), StoreError> {
        let failed = |source| StoreError::OutputFile {
            path: self.target.clone(),
            source,
        };
        self.tmp.as_file().sync_all().map_err(failed)?;
        self.tmp
            .persist(&self.target)
            .map_err(|e| StoreError::OutputFile {
                path: self.target.clone(),
                source: e.error,
            })?;
        Ok(())
    }
}

impl Write for UserFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.tmp.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.tmp.flush()
    }
}

/// Writes `bytes` to the user-named `path` whole or not at all (see [`UserFile`]).
pub fn write_user_file(store: &Store, path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let mut file = UserFile::create(store, path)?;
    file.write_all(bytes)
        .map_err(|source| StoreError::OutputFile {
            path: path.to_path_buf(),
            source,
        })?;
    file.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn store_with_log(dir: &Path) -> (Store, PathBuf) {
        let root = dir.join("store");
        let store = Store::open(&root.display().to_string()).unwrap();
        std::fs::create_dir_all(root.join("tables/episodes/_delta_log")).unwrap();
        let log = root.join("tables/episodes/_delta_log/00000000000000000000.json");
        std::fs::write(&log, "{}").unwrap();
        (store, log)
    }

    #[test]
    fn output_inside_the_store_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (store, log) = store_with_log(dir.path());
        let root = dir.path().join("store");
        let inside = [
            log.clone(),
            root.join("tables/new.parquet"),
            root.join("tables/missing_dir/x.json"),
            dir.path().join("elsewhere/../store/x.csv"),
            root.clone(),
        ];
        std::fs::create_dir(dir.path().join("elsewhere")).unwrap();
        for p in &inside {
            let e = check_output_path(&store, p).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(&p.display().to_string()), "{msg}");
            assert!(msg.contains("inside the store"), "{msg}");
        }
        // A link outside the store that points into it is inside too, dangling or not.
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink(&log, &link).unwrap();
        assert!(check_output_path(&store, &link).is_err());
        let dangling = dir.path().join("dangling.json");
        std::os::unix::fs::symlink(root.join("tables/not_yet.json"), &dangling).unwrap();
        assert!(check_output_path(&store, &dangling).is_err());
        // Beside the store is fine, even with a name that starts like it.
        for p in [dir.path().join("out.csv"), dir.path().join("store2/x.csv")] {
            check_output_path(&store, &p).unwrap();
        }
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "{}");
    }

    #[test]
    fn a_hard_link_to_a_store_file_is_refused_and_left_whole() {
        let dir = tempfile::tempdir().unwrap();
        let (store, log) = store_with_log(dir.path());
        let link = dir.path().join("out.json");
        std::fs::hard_link(&log, &link).unwrap();
        let e = write_user_file(&store, &link, b"[]").unwrap_err();
        assert!(e.to_string().contains("inside the store"), "{e}");
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "{}");
        // A hard link between two files outside the store is just a file to replace,
        // and replacing it leaves the other name's bytes alone.
        let a = dir.path().join("a.json");
        let b = dir.path().join("b.json");
        std::fs::write(&a, "old").unwrap();
        std::fs::hard_link(&a, &b).unwrap();
        write_user_file(&store, &b, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&b).unwrap(), "new");
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old");
    }

    #[test]
    fn an_unfinished_file_leaves_the_target_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = store_with_log(dir.path());
        let out = dir.path().join("out.csv");
        std::fs::write(&out, "before").unwrap();
        let mut file = UserFile::create(&store, &out).unwrap();
        file.write_all(b"half of the new").unwrap();
        drop(file);
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "before");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().flatten().collect();
        assert_eq!(names.len(), 2, "no temporary file is left: {names:?}");
        let mut file = UserFile::create(&store, &out).unwrap();
        file.write_all(b"after").unwrap();
        file.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "after");
        let mode = std::fs::metadata(&out).unwrap().mode() & 0o777;
        assert_eq!(mode, 0o644, "the replaced file keeps its mode");
    }

    #[test]
    fn a_missing_folder_is_named_not_a_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = store_with_log(dir.path());
        let out = dir.path().join("nonexistent/dir/x.arrow");
        let e = write_user_file(&store, &out, b"x").unwrap_err().to_string();
        assert!(e.contains(&out.display().to_string()), "{e}");
        assert!(e.contains("does not exist"), "{e}");
        assert!(!e.contains(".partial"), "{e}");
    }

    #[test]
    fn an_s3_store_has_no_local_root_to_protect() {
        let store = Store::open("s3://bucket/prefix").unwrap();
        check_output_path(&store, Path::new("/tmp/out.json")).unwrap();
    }
}
