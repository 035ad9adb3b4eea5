//! Finding the sources: paths expanded to files, files hashed, URIs recorded.

use crate::error::IngestError;
use crate::source::{SourceLayout, SourceReader};
use crate::source_path::walk;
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
    let f = crate::source_path::open_regular(path)?;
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

/// sha256 and length of the source at `path` that `reader` reads: a file's own,
/// or for a directory the sha256 over each of the files its reader names
/// ([`SourceReader::source_files`]: never a store inside it, nor a note beside
/// the data) by relative path, length and sha256, in path order (the length is
/// then the sum of its files').
pub(super) fn hash_source(
    reader: &dyn SourceReader,
    path: &Path,
) -> Result<(String, u64), IngestError> {
    if !path.is_dir() {
        return hash_file(path).map_err(|e| unreadable(path, &e));
    }
    hash_listed(path, reader.source_files(path)?)
}

/// The error of the file at `path` that could not be read (`e`).
fn unreadable(path: &Path, e: &std::io::Error) -> IngestError {
    IngestError::Unreadable {
        file: path.display().to_string(),
        message: unreadable_reason(path, e),
    }
}

/// The identity a directory source had before its reader named its files: the
/// sha256 over every regular file under it. A store ingested then holds it, and
/// the source unchanged since is found by it (`None`: a file cannot be read).
pub(super) fn legacy_identity(dir: &Path) -> Option<String> {
    let files = crate::source_path::regular_files(dir).ok()?;
    hash_listed(dir, files).ok().map(|(sha, _)| sha)
}

/// The sha256 over `files` (under `dir`) by relative path, length and sha256, in
/// path order, and their total length.
fn hash_listed(dir: &Path, files: Vec<PathBuf>) -> Result<(String, u64), IngestError> {
    let mut named: Vec<(String, PathBuf)> = files
        .into_iter()
        .map(|f| {
            let rel = f
                .strip_prefix(dir)
                .unwrap_or(&f)
                .to_string_lossy()
                .into_owned();
            (rel, f)
        })
        .collect();
    named.sort();
    let mut h = Sha256::new();
    let mut total = 0;
    for (rel, f) in named {
        let (sha, len) = hash_file(&f).map_err(|e| unreadable(&f, &e))?;
        h.update(rel.as_bytes());
        h.update([0]);
        h.update(len.to_le_bytes());
        h.update(sha.as_bytes());
        total += len;
    }
    Ok((hex::encode(h.finalize()), total))
}

/// The sources `paths` name for `reader`: files as [`expand`] finds them, or for a
/// format whose sources are directories, every directory holding its marker.
pub fn expand_sources(
    paths: &[PathBuf],
    reader: &dyn SourceReader,
) -> Result<Vec<PathBuf>, IngestError> {
    match reader.layout() {
        SourceLayout::File => expand(paths, reader.extensions()),
        SourceLayout::Directory { marker } => expand_directories(paths, marker),
    }
}

/// Directories holding `marker` at or under `paths`, in sorted order, not looking
/// inside a found one; a directory with none under it is listed itself (to fail
/// alone, naming the marker it lacks), as is a path that is not a directory.
fn expand_directories(paths: &[PathBuf], marker: &str) -> Result<Vec<PathBuf>, IngestError> {
    let mut out = Vec::new();
    for p in paths {
        if !p.exists() {
            return Err(IngestError::Unreadable {
                file: p.display().to_string(),
                message: "no such file or directory".into(),
            });
        }
        let mut found = Vec::new();
        if p.is_dir() {
            marked(p, marker, &mut found).map_err(|error| IngestError::Io {
                file: p.display().to_string(),
                error,
            })?;
        }
        if found.is_empty() {
            found.push(p.clone());
        }
        found.sort();
        out.extend(found);
    }
    let mut seen = HashSet::new();
    out.retain(|p| seen.insert(std::fs::canonicalize(p).unwrap_or_else(|_| p.clone())));
    Ok(out)
}

/// Directories at or under `dir` that hold `marker`, each real directory entered once.
fn marked(dir: &Path, marker: &str, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut seen = HashSet::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(d) = pending.pop() {
        if !seen.insert(std::fs::canonicalize(&d)?) {
            continue;
        }
        if d.join(marker).is_file() {
            out.push(d);
            continue;
        }
        for entry in std::fs::read_dir(&d)? {
            let path = entry?.path();
            if path.is_dir() {
                pending.push(path);
            }
        }
    }
    Ok(())
}

/// Bytes of the source at `path`: a file's length, or a directory's files' total.
pub(super) fn source_len(path: &Path) -> u64 {
    if !path.is_dir() {
        return std::fs::metadata(path).map_or(0, |m| m.len());
    }
    let mut files = Vec::new();
    let _ = walk(path, None, &mut files);
    files
        .iter()
        .map(|f| std::fs::metadata(f).map_or(0, |m| m.len()))
        .sum()
}

/// Files named by `paths`: files as given, directories searched recursively for
/// `extensions`, in sorted order; duplicates removed.
pub fn expand(paths: &[PathBuf], extensions: &[&str]) -> Result<Vec<PathBuf>, IngestError> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut found = Vec::new();
            walk(p, Some(extensions), &mut found).map_err(|error| IngestError::Io {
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

/// Whether `path` is a symbolic link (dangling or not).
fn is_symlink(path: &Path) -> bool {
    path.symlink_metadata()
        .is_ok_and(|m| m.file_type().is_symlink())
}

/// Why the file at `path` could not be opened: `e`, or for a link that leads
/// nowhere, where it leads.
fn unreadable_reason(path: &Path, e: &std::io::Error) -> String {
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
