//! Paths a command is writing that must not outlive it: the temporary file or
//! staging folder beside a user-named output. Each is registered while it exists
//! ([`Pending`]); a SIGTERM, SIGINT or SIGHUP removes every registered path before
//! the process dies as the signal would have it. A `kill -9` cannot be caught:
//! the next writer of the same output removes what a dead process left
//! ([`crate::user_dir`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};

/// The paths registered now, by registration number.
static PENDING: Mutex<BTreeMap<u64, PathBuf>> = Mutex::new(BTreeMap::new());
/// The next registration number.
static NEXT: AtomicU64 = AtomicU64::new(0);
/// Set once the signal thread runs.
static HANDLER: OnceLock<()> = OnceLock::new();

/// A path removed at a terminating signal for as long as this guard lives;
/// dropping it (the path was renamed into place, or removed) forgets the path.
#[derive(Debug)]
pub struct Pending {
    id: u64,
}

impl Pending {
    /// Registers `path` (a file or a folder) for removal at a terminating signal.
    pub fn register(path: &Path) -> Pending {
        HANDLER.get_or_init(install);
        let id = NEXT.fetch_add(1, Ordering::Relaxed);
        pending().insert(id, path.to_path_buf());
        Pending { id }
    }
}

impl Drop for Pending {
    fn drop(&mut self) {
        pending().remove(&self.id);
    }
}

/// The registry, even if a thread panicked while holding it.
fn pending() -> MutexGuard<'static, BTreeMap<u64, PathBuf>> {
    PENDING.lock().unwrap_or_else(|e| e.into_inner())
}

/// Starts the thread that, at a terminating signal, removes the registered paths
/// and then lets the signal take its default course (the process ends as killed).
fn install() {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = match signal_hook::iterator::Signals::new([SIGTERM, SIGINT, SIGHUP]) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!(
                "cannot watch for signals ({e}): an interrupted write may leave its temporary file"
            );
            return;
        }
    };
    std::thread::spawn(move || {
        if let Some(signal) = signals.forever().next() {
            remove_all();
            let _ = signal_hook::low_level::emulate_default_handler(signal);
            std::process::exit(128 + signal);
        }
    });
}

/// Removes every registered path.
fn remove_all() {
    for path in pending().values() {
        remove(path);
    }
}

/// Removes `path`: a folder with what it holds, or a file (a link itself, never
/// what it points to).
fn remove(path: &Path) {
    let _ = match path.symlink_metadata() {
        Ok(m) if m.is_dir() => std::fs::remove_dir_all(path),
        Ok(_) => std::fs::remove_file(path),
        Err(_) => Ok(()),
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_registered_path_is_forgotten_when_its_guard_drops() {
        let dir = tempfile::tempdir().unwrap();
        let kept = dir.path().join("kept");
        let gone = dir.path().join("gone");
        std::fs::write(&kept, "x").unwrap();
        std::fs::create_dir(&gone).unwrap();
        std::fs::write(gone.join("inner"), "y").unwrap();
        let forgotten = Pending::register(&kept);
        let held = Pending::register(&gone);
        drop(forgotten);
        // Other tests register paths of their own meanwhile: look at these two only.
        let registered: Vec<PathBuf> = pending().values().cloned().collect();
        assert!(
            !registered.contains(&kept),
            "a dropped guard's path is forgotten"
        );
        assert!(registered.contains(&gone));
        remove(&gone);
        assert!(!gone.exists(), "a folder is removed with what it holds");
        drop(held);
        assert!(kept.exists());
    }
}
