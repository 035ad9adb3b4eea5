//! Files that users' commands write at paths the user names (`sql --output`, `bank
//! export --out`, `synth --out`, `sim collect --hdf5-out`, `export lerobot --out`):
//! the one guard they all go through. A path is made absolute and resolved (its
//! existing part through symbolic links, `..` in the part that does not exist yet
//! lexically, as creating it would resolve it), and refused inside the store (a
//! hard link to a store file too). A file is written under a new temporary name
//! beside its target, created exclusively (never through a name planted there),
//! and renamed into place, so the target is never truncated in place and a failed
//! or interrupted write leaves it as it was.

use crate::cleanup::Pending;
use crate::error::StoreError;
use crate::Store;
use std::collections::HashSet;
use std::io::Write;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Component, Path, PathBuf};

/// Mode of a file this guard creates where no file was (the usual umask's result).
const NEW_FILE_MODE: u32 = 0o644;

/// What a user-named output must stay out of: a store's local root. A store with
/// no local root (`s3://`, `memory://`), or a write with no store at hand (the
/// default), has nothing to protect; paths are resolved all the same.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct OutputGuard {
    root: Option<PathBuf>,
}

impl OutputGuard {
    /// The guard of `store`'s local root, if it has one.
    pub fn of(store: &Store) -> OutputGuard {
        OutputGuard {
            root: local_root(store),
        }
    }

    /// `path` as a command writes it: absolute and resolved (see the module doc),
    /// refused when it lies inside the store root (`--output
    /// <store>/tables/episodes/_delta_log/…json` would overwrite a table, and so
    /// would `missing/../<store>/…`). An existing file with other hard links is
    /// refused when one of them is a file of the store.
    pub fn output_path(&self, path: &Path) -> Result<PathBuf, StoreError> {
        let resolved = resolve(path);
        let Some(root) = &self.root else {
            return Ok(resolved);
        };
        let refused = || StoreError::OutputInStore {
            path: path.to_path_buf(),
            store: root.display().to_string(),
        };
        if resolved.starts_with(root) {
            return Err(refused());
        }
        match std::fs::metadata(&resolved) {
            Ok(m) if m.is_file() && m.nlink() > 1 && holds_inode(root, m.dev(), m.ino()) => {
                Err(refused())
            }
            _ => Ok(resolved),
        }
    }
}

/// `path` as a command writes it, refused inside `store` (see
/// [`OutputGuard::output_path`]).
pub fn output_path(store: &Store, path: &Path) -> Result<PathBuf, StoreError> {
    OutputGuard::of(store).output_path(path)
}

/// Refuses `path` as a place for a command to write (see [`output_path`]).
pub fn check_output_path(store: &Store, path: &Path) -> Result<(), StoreError> {
    output_path(store, path).map(|_| ())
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
/// would follow too), then the components below it with `.` dropped and each `..`
/// taking away the component before it: a folder that does not exist holds no
/// links, so that is where creating the path would put it.
fn resolve(path: &Path) -> PathBuf {
    let absolute = std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf());
    let mut here = absolute.clone();
    let mut below: Vec<std::ffi::OsString> = Vec::new();
    for _ in 0..64 {
        if let Ok(c) = std::fs::canonicalize(&here) {
            return below
                .iter()
                .rev()
                .fold(c, |p, name| join_lexically(p, name.as_os_str()));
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
            // `Path::file_name` is `None` for a last component `..`: it is kept
            // below, to take away what comes before it.
            (Some(parent), None) => {
                below.push(std::ffi::OsString::from(".."));
                here = parent.to_path_buf();
            }
            _ => break,
        }
    }
    absolute
}

/// `base` followed by the component `name`, `..` and `.` applied to the path text.
fn join_lexically(mut base: PathBuf, name: &std::ffi::OsStr) -> PathBuf {
    match Path::new(name).components().next() {
        Some(Component::ParentDir) => {
            base.pop();
        }
        Some(Component::CurDir) | None => {}
        Some(_) => base.push(name),
    }
    base
}

/// A file being written at a user-named path, in any writer's hands (`F`: a
/// `std::fs::File`, an HDF5 file): checked by [`output_path`], created new under a
/// random temporary name in the target's folder, and renamed onto the target by
/// [`Staged::commit_with`]. Dropped uncommitted, or at a terminating signal, it
/// leaves nothing behind.
pub struct Staged<F> {
    target: PathBuf,
    shown: PathBuf,
    tmp: tempfile::NamedTempFile<F>,
    _pending: Pending,
}

impl<F> Staged<F> {
    /// Checks `path` with `guard` and creates its temporary file with `create`,
    /// which must create the path it is given exclusively (`O_EXCL`): a name that
    /// exists is tried again under another.
    pub fn create_with(
        guard: &OutputGuard,
        path: &Path,
        create: impl FnMut(&Path) -> std::io::Result<F>,
    ) -> Result<Self, StoreError> {
        // A link as the target is followed: the rename replaces the link itself,
        // so the file is written beside what it names.
        let target = guard.output_path(path)?;
        let failed = |error| StoreError::OutputFile {
            path: path.to_path_buf(),
            error,
        };
        let dir = target.parent().unwrap_or(Path::new("/"));
        if !dir.is_dir() {
            return Err(failed(std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("its folder {} does not exist", dir.display()),
            )));
        }
        let name = target.file_name().unwrap_or_default().to_string_lossy();
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".partial")
            .make_in(dir, create)
            .map_err(failed)?;
        Ok(Self {
            _pending: Pending::register(tmp.path()),
            target,
            shown: path.to_path_buf(),
            tmp,
        })
    }

    /// The writer of the temporary file.
    pub fn file_mut(&mut self) -> &mut F {
        self.tmp.as_file_mut()
    }

    /// Finishes the writer with `finish` (flush, sync, close) and renames the
    /// written file onto the target; returns the target's resolved path.
    pub fn commit_with(
        self,
        finish: impl FnOnce(F) -> std::io::Result<()>,
    ) -> Result<PathBuf, StoreError> {
        let failed = |error| StoreError::OutputFile {
            path: self.shown.clone(),
            error,
        };
        let (file, tmp) = self.tmp.into_parts();
        finish(file).map_err(failed)?;
        tmp.persist(&self.target).map_err(|e| failed(e.error))?;
        Ok(self.target)
    }
}

/// A plain file at a user-named path (see [`Staged`]).
pub type UserFile = Staged<std::fs::File>;

impl Staged<std::fs::File> {
    /// Checks `path` against the store and creates its temporary file, with the
    /// mode of the file it replaces (or the usual mode of a new file).
    pub fn create(store: &Store, path: &Path) -> Result<Self, StoreError> {
        let mode = std::fs::metadata(path).map_or(NEW_FILE_MODE, |m| m.mode() & 0o7777);
        Self::create_with(&OutputGuard::of(store), path, |p| {
            std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .mode(mode)
                .open(p)
        })
    }

    /// Syncs the written bytes and renames them onto the target.
    pub fn commit(self) -> Result<(), StoreError> {
        self.commit_with(|f| f.sync_all()).map(|_| ())
    }
}

impl Write for Staged<std::fs::File> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.tmp.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.tmp.flush()
    }
}

/// Writes `bytes` to the user-named `path` whole or not at all (see [`Staged`]).
pub fn write_user_file(store: &Store, path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let mut file = UserFile::create(store, path)?;
    file.write_all(bytes)
        .map_err(|error| StoreError::OutputFile {
            path: path.to_path_buf(),
            error,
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
            dir.path().join("nosuch/../store/tables/x.csv"),
            dir.path().join("nosuch/deeper/../../store/x.csv"),
            dir.path().join("nosuch/./../store"),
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
    fn a_missing_folder_then_dotdot_resolves_where_creating_it_would() {
        let dir = tempfile::tempdir().unwrap();
        let (store, _) = store_with_log(dir.path());
        let real = std::fs::canonicalize(dir.path()).unwrap();
        let p = dir.path().join("nosuch/../out/./x.json");
        assert_eq!(output_path(&store, &p).unwrap(), real.join("out/x.json"));
        // The doubled message of a missing folder is said once.
        let e = write_user_file(&store, &p, b"x").unwrap_err().to_string();
        assert_eq!(e.matches("does not exist").count(), 1, "{e}");
    }

    #[test]
    fn a_name_planted_where_the_temporary_file_goes_is_never_written_through() {
        let dir = tempfile::tempdir().unwrap();
        let (store, log) = store_with_log(dir.path());
        let out = dir.path().join("out.h5");
        let mut planted = 0;
        let mut file = Staged::create_with(&OutputGuard::of(&store), &out, |p| {
            if planted == 0 {
                // Someone put a link to a store file at the name just drawn.
                std::os::unix::fs::symlink(&log, p).unwrap();
            }
            planted += 1;
            std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(p)
        })
        .unwrap();
        assert_eq!(planted, 2, "the planted name is passed over for a new one");
        file.file_mut().write_all(b"new").unwrap();
        file.commit_with(|f| f.sync_all()).unwrap();
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "new");
        assert_eq!(std::fs::read_to_string(&log).unwrap(), "{}");
    }

    #[test]
    fn an_s3_store_has_no_local_root_to_protect() {
        let store = Store::open("s3://bucket/prefix").unwrap();
        check_output_path(&store, Path::new("/tmp/out.json")).unwrap();
    }
}
