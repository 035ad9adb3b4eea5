//! Pretrained encoders that `make setup` installs: a name such as `effnet-lite0`
//! stands for the spec file the setup's export wrote, so `--encoder effnet-lite0`
//! needs no path.
//!
//! The models folder is `RAIDSTORE_MODELS` when set (and then only it); otherwise the
//! repository's `models/` (its path baked in at build time: where `make setup` writes),
//! then a `models/` beside the executable or the working directory, walking up. The
//! first folder holding the encoder's spec wins.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

/// The variable that names the one folder pretrained models are looked up in.
pub const MODELS_ENV: &str = "RAIDSTORE_MODELS";

/// A pretrained encoder installed by setup: its name and where its spec lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pretrained {
    /// The `--encoder` name, also the spec's `name`.
    pub name: &'static str,
    /// The spec file, relative to a models folder.
    pub spec: &'static str,
    /// The command that installs it, for the error of a missing one.
    pub setup: &'static str,
}

/// Every pretrained encoder setup installs.
pub static PRETRAINED: &[Pretrained] = &[
    Pretrained {
        name: "effnet-lite0",
        spec: "effnet-lite0/effnet_lite0.json",
        setup: "make setup (or .venv/bin/python features/export/export_effnet_lite0.py --out models/effnet-lite0)",
    },
    Pretrained {
        name: "effnet-lite0-384",
        spec: "effnet-lite0-384/effnet_lite0_384.json",
        setup: "make setup (or .venv/bin/python features/export/export_effnet_lite0.py --project 384 --out models/effnet-lite0-384)",
    },
];

/// The pretrained encoder called `name`, if any.
pub fn pretrained(name: &str) -> Option<&'static Pretrained> {
    PRETRAINED.iter().find(|p| p.name == name)
}

/// The folders searched, in order, given `RAIDSTORE_MODELS` (`env`), the build-time
/// repository folder and the starting points of the upward walk.
fn search_dirs(env: Option<OsString>, built: &Path, starts: &[PathBuf]) -> Vec<PathBuf> {
    if let Some(dir) = env.filter(|d| !d.is_empty()) {
        return vec![PathBuf::from(dir)];
    }
    let mut dirs = vec![built.to_path_buf()];
    for start in starts {
        for d in start.ancestors() {
            let m = d.join("models");
            if !dirs.contains(&m) {
                dirs.push(m);
            }
        }
    }
    dirs
}

/// The models folders of this process, in the order they are searched.
pub fn models_dirs() -> Vec<PathBuf> {
    let built = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../models"));
    let starts: Vec<PathBuf> = [std::env::current_exe().ok(), std::env::current_dir().ok()]
        .into_iter()
        .flatten()
        .collect();
    search_dirs(std::env::var_os(MODELS_ENV), built, &starts)
}

impl Pretrained {
    /// The spec file in the first of `dirs` that holds it.
    pub fn find_in(&self, dirs: &[PathBuf]) -> Option<PathBuf> {
        dirs.iter().map(|d| d.join(self.spec)).find(|p| p.is_file())
    }

    /// The installed spec file, if setup has written it.
    pub fn installed(&self) -> Option<PathBuf> {
        self.find_in(&models_dirs())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_variable_alone_decides_when_set_else_repository_then_upward() {
        let built = Path::new("/repo/models");
        let only = search_dirs(Some("/elsewhere".into()), built, &["/a/b".into()]);
        assert_eq!(only, vec![PathBuf::from("/elsewhere")]);
        let walk = search_dirs(Some("".into()), built, &["/a/b".into(), "/a".into()]);
        let want: Vec<PathBuf> = ["/repo/models", "/a/b/models", "/a/models", "/models"]
            .iter()
            .map(PathBuf::from)
            .collect();
        assert_eq!(walk, want);
    }

    #[test]
    fn the_first_folder_holding_the_spec_wins() {
        let root = tempfile::tempdir().unwrap();
        let (a, b, c) = (
            root.path().join("a"),
            root.path().join("b"),
            root.path().join("c"),
        );
        let p = pretrained("effnet-lite0").unwrap();
        for d in [&b, &c] {
            std::fs::create_dir_all(d.join(p.spec).parent().unwrap()).unwrap();
            std::fs::write(d.join(p.spec), "{}").unwrap();
        }
        let dirs = vec![a.clone(), b.clone(), c];
        assert_eq!(p.find_in(&dirs), Some(b.join(p.spec)));
        assert_eq!(p.find_in(&[a]), None);
        assert!(pretrained("effnet-lite1").is_none());
        assert_eq!(
            pretrained("effnet-lite0-384").map(|p| p.spec),
            Some("effnet-lite0-384/effnet_lite0_384.json")
        );
    }
}
