//! The paths a source names and the files it opens: a path a source gives
//! relative to its own folder (a LeRobot template filled) must stay inside that
//! folder, and only regular files are opened (a FIFO would block the run forever,
//! a device would never end). Links are followed: a dataset in the Hugging Face
//! cache is links into its blob store, and what they lead to is hashed as the
//! source's identity like any other file.

use std::collections::HashSet;
use std::path::{Component, Path, PathBuf};

/// Why a path a source names is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Escape {
    /// An absolute path.
    #[error("`{0}` is absolute; a source names its files relative to its own folder")]
    Absolute(String),
    /// A path with a `..`: after a linked folder it leads out of it, so none is
    /// taken.
    #[error("`{0}` climbs with `..`; a source names its files below its own folder")]
    Climbs(String),
}

/// `relative` under `dir`, refused when it is absolute or holds a `..` (which,
/// after a folder that is a link, would climb out of the link's target).
pub fn inside(dir: &Path, relative: &str) -> Result<PathBuf, Escape> {
    for c in Path::new(relative).components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => return Err(Escape::Climbs(relative.to_string())),
            Component::RootDir | Component::Prefix(_) => {
                return Err(Escape::Absolute(relative.to_string()))
            }
        }
    }
    Ok(dir.join(relative))
}

/// Whether `path` leads to a regular file (through links).
pub fn is_regular_file(path: &Path) -> bool {
    std::fs::metadata(path).is_ok_and(|m| m.is_file())
}

/// Opens `path` for reading when it is a regular file (through links); anything
/// else is refused without opening it.
pub fn open_regular(path: &Path) -> std::io::Result<std::fs::File> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!(
                "not a regular file ({}); only files are read",
                kind_of(&meta)
            ),
        ));
    }
    std::fs::File::open(path)
}

/// Reads the whole regular file at `path` (see [`open_regular`]).
pub fn read_regular(path: &Path) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let mut bytes = Vec::new();
    open_regular(path)?.read_to_end(&mut bytes)?;
    Ok(bytes)
}

/// Every regular file under `dir`, sorted (what a directory source holds when its
/// reader names no narrower set). A link to a file is followed (the Hugging Face
/// cache links each file to its blob); a link to a folder is not, so the listing
/// stays inside `dir` (a `meta/x -> /` would otherwise take in the whole disk).
pub fn regular_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        for entry in std::fs::read_dir(&d)? {
            let path = entry?.path();
            let own = path.symlink_metadata()?;
            if own.is_dir() {
                pending.push(path);
            } else if is_regular_file(&path) {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files)
}

/// Collects the files under `dir` with one of `extensions` (every file for
/// `None`), entering each real directory once (so symlink loops end) and listing
/// each real file once, however many links reach it.
pub(crate) fn walk(
    dir: &Path,
    extensions: Option<&[&str]>,
    out: &mut Vec<PathBuf>,
) -> std::io::Result<()> {
    let mut dirs_seen = HashSet::new();
    let mut files_seen = HashSet::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        if !dirs_seen.insert(std::fs::canonicalize(&d)?) {
            continue;
        }
        for entry in std::fs::read_dir(&d)? {
            let path = entry?.path();
            if path.is_dir() {
                pending.push(path);
            } else if extensions.is_none_or(|x| has_extension(&path, x)) {
                // A link that leads nowhere has no canonical path: it is listed as
                // itself, and fails alone when it is read.
                let real = std::fs::canonicalize(&path).unwrap_or_else(|_| path.clone());
                if files_seen.insert(real) {
                    out.push(path);
                }
            }
        }
    }
    Ok(())
}

/// Whether `path` ends in one of `extensions` (case-insensitive), as the readers'
/// folder search counts a file as theirs.
pub fn has_extension(path: &Path, extensions: &[&str]) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| extensions.contains(&e.to_ascii_lowercase().as_str()))
}

/// What a path that is not a regular file is, in words.
fn kind_of(meta: &std::fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = meta.file_type();
    if t.is_dir() {
        "a folder"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_socket() {
        "a socket"
    } else if t.is_block_device() || t.is_char_device() {
        "a device"
    } else {
        "not a file"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_that_leave_the_folder_are_refused() {
        let dir = Path::new("/data/ds");
        assert_eq!(
            inside(dir, "data/chunk-000/file-000.parquet").unwrap(),
            dir.join("data/chunk-000/file-000.parquet")
        );
        for bad in [
            "../elsewhere/stolen.parquet",
            "data/../../x",
            "link/../x",
            "/etc/passwd",
        ] {
            let e = inside(dir, bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn a_fifo_is_refused_without_being_opened() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe.parquet");
        let status = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(status.success());
        // Opening it would block until a writer came: refused at once instead.
        let e = open_regular(&fifo).unwrap_err().to_string();
        assert!(e.contains("a FIFO"), "{e}");
        assert!(!is_regular_file(&fifo));
        std::fs::write(dir.path().join("f"), b"x").unwrap();
        assert_eq!(read_regular(&dir.path().join("f")).unwrap(), b"x");
    }
}
