//! The output folder, written atomically: everything goes into a hidden folder
//! beside `--out`, renamed into place at the end, so a reader sees the whole dataset
//! or none of it, and a failed export leaves nothing behind.

use crate::error::InteropError;
use std::path::{Path, PathBuf};

/// A dataset folder being written.
#[derive(Debug)]
pub struct Staging {
    out: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl Staging {
    /// Refuses an `out` that exists and is not an empty folder, then creates the
    /// temporary folder beside it.
    pub fn begin(out: &Path) -> Result<Staging, InteropError> {
        if out.exists() {
            let empty = std::fs::read_dir(out)
                .map(|mut d| d.next().is_none())
                .unwrap_or(false);
            if !empty {
                return Err(InteropError::OutNotEmpty {
                    path: out.to_path_buf(),
                });
            }
        }
        let name = out
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "export".into());
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| InteropError::io(&parent, e))?;
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let tmp = parent.join(format!(
            ".{name}.raidstore-export-{}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir(&tmp).map_err(|e| InteropError::io(&tmp, e))?;
        Ok(Staging {
            out: out.to_path_buf(),
            tmp,
            committed: false,
        })
    }

    /// The folder to write into.
    pub fn dir(&self) -> &Path {
        &self.tmp
    }

    /// Renames the written folder to `out` (replacing an empty folder there).
    pub fn commit(mut self) -> Result<PathBuf, InteropError> {
        if self.out.is_dir() {
            // Only an empty folder gets here (checked in `begin`); one filled since
            // makes this fail, and the export with it.
            std::fs::remove_dir(&self.out).map_err(|e| InteropError::io(&self.out, e))?;
        }
        std::fs::rename(&self.tmp, &self.out).map_err(|e| InteropError::io(&self.out, e))?;
        self.committed = true;
        Ok(self.out.clone())
    }
}

impl Drop for Staging {
    /// An export that did not commit removes what it wrote.
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_appears_whole_or_not_at_all() {
        let root = tempfile::tempdir().unwrap();
        let out = root.path().join("a/ds");
        let s = Staging::begin(&out).unwrap();
        std::fs::write(s.dir().join("x"), b"1").unwrap();
        assert!(!out.exists());
        s.commit().unwrap();
        assert_eq!(std::fs::read(out.join("x")).unwrap(), b"1");
        // A non-empty --out is refused, naming it.
        let err = Staging::begin(&out).unwrap_err().to_string();
        assert!(err.contains("exists and is not empty"), "{err}");
        // An abandoned export leaves nothing.
        let other = root.path().join("b");
        std::fs::create_dir(&other).unwrap();
        let s = Staging::begin(&other).unwrap();
        let tmp = s.dir().to_path_buf();
        drop(s);
        assert!(!tmp.exists() && other.exists());
        assert_eq!(std::fs::read_dir(root.path()).unwrap().count(), 2);
    }
}
