//! Finding the sources: paths expanded to files, files hashed, URIs recorded.

use crate::error::IngestError;
use sha2::{Digest, Sha256};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// The URI a local file is recorded under: its canonical path.
pub(super) fn canonical_uri(path: &Path) -> String {
    std::fs::canonicalize(path)
        .unwrap_or_else(|_| path.to_path_buf())
        .display()
        .to_string()
}

/// Bytes of a file hashed through one map at a time.
const HASH_WINDOW: u64 = 64 << 20;

/// sha256 and length of the file at `path`, hashed through read-only maps of
/// [`HASH_WINDOW`] bytes at a time: the pages come from the page cache (where the
/// decoder, a file behind, finds them again) without a copy into a buffer, and
/// resident memory stays at one window however large the file.
pub(super) fn hash_file(path: &Path) -> std::io::Result<(String, u64)> {
    let f = std::fs::File::open(path)?;
    let len = f.metadata()?.len();
    let mut h = Sha256::new();
    let mut offset = 0;
    while offset < len {
        let window = HASH_WINDOW.min(len - offset);
        // SAFETY: as for the MCAP reader's map: a source is a finished file by
        // contract (its sha256 is its identity), nothing in raidstore writes one, and
        // the map is read-only and dropped at once.
        let map = unsafe {
            memmap2::MmapOptions::new()
                .offset(offset)
                .len(window as usize)
                .populate()
                .map(&f)
        }?;
        h.update(&map[..]);
        offset += window;
    }
    Ok((hex::encode(h.finalize()), len))
}

/// Files named by `paths`: files as given, directories searched recursively for
/// `extensions`, in sorted order; duplicates removed.
pub fn expand(paths: &[PathBuf], extensions: &[&str]) -> Result<Vec<PathBuf>, IngestError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found = Vec::new();
            walk(p, extensions, &mut found).map_err(|error| IngestError::Io {
                file: p.display().to_string(),
                error,
            })?;
            found.sort();
            out.extend(found);
        } else if p.exists() || is_symlink(p) {
            // A dangling link is a bad source of its own: it fails alone when read.
            out.push(p.clone());
        } else {
            return Err(IngestError::Unreadable {
                file: p.display().to_string(),
                message: "no such file or directory".into(),
            });
        }
    }
    let mut seen = HashSet::new();
    out.retain(|p| seen.insert(p.clone()));
    Ok(out)
}

/// Collects matching files under `dir`, entering each real directory once (so
/// symlink loops end) and listing each real file once, however many links reach it.
fn walk(dir: &Path, extensions: &[&str], out: &mut Vec<PathBuf>) -> std::io::Result<()> {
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
            } else if has_extension(&path, extensions) {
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

/// Whether `path` is a symbolic link (dangling or not).
fn is_symlink(path: &Path) -> bool {
    path.symlink_metadata()
        .is_ok_and(|m| m.file_type().is_symlink())
}

/// Why the file at `path` could not be opened: `e`, or for a link that leads
/// nowhere, where it leads.
pub(super) fn unreadable_reason(path: &Path, e: &std::io::Error) -> String {
    match std::fs::read_link(path) {
        Ok(target) if !path.exists() => {
            format!(
                "a symbolic link to `{}`, which does not exist",
                target.display()
            )
        }
        _ => e.to_string(),
    }
}

/// Whether `path` ends in one of `extensions` (case-insensitive), as the readers'
/// folder search counts a file as theirs.
pub fn has_extension(path: &Path, extensions: &[&str]) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| extensions.contains(&e.to_ascii_lowercase().as_str()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn expand_finds_sources_in_sorted_order() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        for f in ["b.hdf5", "a.HDF5", "sub/c.h5", "notes.txt"] {
            std::fs::write(dir.path().join(f), "x").unwrap();
        }
        let found = expand(&[dir.path().to_path_buf()], &["hdf5", "h5"]).unwrap();
        let names: Vec<_> = found
            .iter()
            .map(|p| p.strip_prefix(dir.path()).unwrap().display().to_string())
            .collect();
        assert_eq!(names, ["a.HDF5", "b.hdf5", "sub/c.h5"]);
        let missing = expand(&[dir.path().join("nope")], &["hdf5"])
            .unwrap_err()
            .to_string();
        assert!(missing.contains("no such file"), "{missing}");
    }

    #[cfg(unix)]
    #[test]
    fn expand_reads_each_file_once_through_symlink_loops() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.hdf5"), "x").unwrap();
        std::os::unix::fs::symlink(".", dir.path().join("loop1")).unwrap();
        std::os::unix::fs::symlink(".", dir.path().join("loop2")).unwrap();
        std::os::unix::fs::symlink("a.hdf5", dir.path().join("b.hdf5")).unwrap();
        let found = expand(&[dir.path().to_path_buf()], &["hdf5"]).unwrap();
        assert_eq!(found.len(), 1, "{found:?}");
    }

    #[cfg(unix)]
    #[test]
    fn a_dangling_symlink_is_listed_to_fail_alone() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.hdf5"), "x").unwrap();
        let link = dir.path().join("gone.hdf5");
        std::os::unix::fs::symlink("moved-away.hdf5", &link).unwrap();
        let found = expand(&[dir.path().to_path_buf()], &["hdf5"]).unwrap();
        assert_eq!(found, [dir.path().join("a.hdf5"), link.clone()]);
        let named = expand(std::slice::from_ref(&link), &["hdf5"]).unwrap();
        assert_eq!(
            named,
            std::slice::from_ref(&link),
            "named alone, it is listed too"
        );
        let e = hash_file(&link).unwrap_err();
        let why = unreadable_reason(&link, &e);
        assert!(
            why.contains("moved-away.hdf5") && why.contains("does not exist"),
            "{why}"
        );
    }
}
