//! The layout of a GRPO run folder: the names of a checkpoint generation's files
//! (the head checkpoint format, so `raidstore eval` takes a GRPO run like any
//! other), where each generation lies, and cleaning up the ones no manifest lists.
//!
//! Each checkpoint is one generation: its files go to a folder of their own,
//! `runs/<id>/gen-<n>/`, then the manifest that lists them (by path inside the run
//! folder) replaces the previous one, and only then are the previous generation's
//! files removed. A crash at any point leaves a manifest whose files are all there;
//! readers follow the manifest to its generation ([`current_file`]). Writing and
//! reading a generation is [`crate::grpo::generation`].

use raid_schemas::RunManifest;
use raid_store::Store;
use std::collections::{BTreeMap, BTreeSet};

/// The `kind` of GRPO run manifests.
pub const GRPO_KIND: &str = "grpo";

/// Weights of the best mean reward (what `raidstore eval` loads).
pub const BEST_REWARD: &str = "model.safetensors";
/// Weights of the best group success rate.
pub const BEST_SUCCESS: &str = "best_success.safetensors";
/// Weights after the last update.
pub const LAST: &str = "last.safetensors";
/// Adam moments and step count, for `--resume`.
pub const OPTIMIZER: &str = "optimizer.safetensors";
/// The per-update log.
pub const LOG: &str = "updates.json";
/// Mean and max reward per update.
pub const REWARD_PNG: &str = "reward.png";
/// Group success rate per update.
pub const SUCCESS_PNG: &str = "success.png";
/// KL to the reference per update.
pub const KL_PNG: &str = "kl.png";

/// Prefix of a generation's folder inside the run folder.
const GENERATION_PREFIX: &str = "gen-";

/// Why a manifest's files are no one checkpoint generation.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GenerationError {
    /// A listed file is in a folder that is no generation's.
    #[error("the manifest lists `{0}`, outside any checkpoint generation")]
    Outside(String),
    /// The listed files are in several generations' folders.
    #[error("the manifest lists files of several checkpoint generations: {0:?}")]
    Several(BTreeSet<u64>),
}

/// The folder of checkpoint generation `n` (from 1) inside the run folder.
pub fn generation_dir(n: u64) -> String {
    format!("{GENERATION_PREFIX}{n:06}")
}

/// The path inside the run folder of file `name` of generation `n` (generation 0:
/// the top of the folder, where GRPO runs kept their files before generations).
pub fn generation_file(n: u64, name: &str) -> String {
    match n {
        0 => name.to_string(),
        n => format!("{}/{name}", generation_dir(n)),
    }
}

/// The generation a GRPO manifest lists: the folder all its files are in (0 when
/// they are at the top of the run folder). Refuses a manifest whose files are in
/// several folders or in one that is not a generation.
pub fn generation(m: &RunManifest) -> Result<u64, GenerationError> {
    generation_of(&m.files)
}

/// Where file `name` of run `m` lies inside its run folder: for a GRPO run, in the
/// generation its manifest lists; for any other run, at the top (`name` itself).
pub fn current_file(m: &RunManifest, name: &str) -> Result<String, GenerationError> {
    file_of(&m.kind, &m.files, name)
}

/// [`current_file`] of a run of `kind` whose manifest lists `listed`.
fn file_of(
    kind: &str,
    listed: &BTreeMap<String, String>,
    name: &str,
) -> Result<String, GenerationError> {
    if kind != GRPO_KIND {
        return Ok(name.to_string());
    }
    Ok(generation_file(generation_of(listed)?, name))
}

/// [`generation`] of a manifest that lists `listed`.
fn generation_of(listed: &BTreeMap<String, String>) -> Result<u64, GenerationError> {
    let mut found = BTreeSet::new();
    for key in listed.keys() {
        let n = match key.split_once('/') {
            None => 0,
            Some((dir, _)) => dir
                .strip_prefix(GENERATION_PREFIX)
                .and_then(|n| n.parse::<u64>().ok())
                .filter(|n| *n > 0)
                .ok_or_else(|| GenerationError::Outside(key.clone()))?,
        };
        found.insert(n);
    }
    match found.len() {
        0 | 1 => Ok(found.first().copied().unwrap_or(0)),
        _ => Err(GenerationError::Several(found)),
    }
}

/// After the manifest of generation `current` replaced the one that listed
/// `previous`: removes from run folder `dir` the files `previous` lists and the new
/// manifest (`listed`) does not, and every other generation's folder (what a crash
/// before a manifest, or during an earlier removal, left). A failure is logged,
/// not returned: the new checkpoint is already whole.
pub(crate) async fn remove_previous(
    store: &Store,
    dir: &str,
    previous: &BTreeMap<String, String>,
    listed: &BTreeMap<String, String>,
    current: u64,
) {
    let mut stale: Vec<String> = previous
        .keys()
        .filter(|k| !listed.contains_key(*k))
        .map(|k| format!("{dir}/{k}"))
        .collect();
    let folders = match stale_generations(store, dir, current).await {
        Ok((folders, files)) => {
            stale.extend(files);
            folders
        }
        Err(e) => {
            tracing::warn!("cannot list the old checkpoints in {dir}: {e}");
            Vec::new()
        }
    };
    stale.sort();
    stale.dedup();
    for path in stale {
        if let Err(e) = store.delete_object(&path).await {
            tracing::warn!("cannot remove {path} of an old checkpoint: {e}");
        }
    }
    for folder in folders {
        remove_empty_local_dir(store, &folder);
    }
}

/// The generation folders of `dir` other than `current`'s, and every file in them.
async fn stale_generations(
    store: &Store,
    dir: &str,
    current: u64,
) -> Result<(Vec<String>, Vec<String>), raid_store::StoreError> {
    let keep = generation_dir(current);
    let (mut folders, mut files) = (Vec::new(), Vec::new());
    for name in store.list_dirs(dir).await? {
        if name.starts_with(GENERATION_PREFIX) && name != keep {
            let folder = format!("{dir}/{name}");
            for file in store.list_objects(&folder).await? {
                files.push(format!("{folder}/{file}"));
            }
            folders.push(folder);
        }
    }
    Ok((folders, files))
}

/// Removes folder `rel` of a store on the local filesystem if it is empty (object
/// stores have no folders; a local one keeps them after their files are deleted).
fn remove_empty_local_dir(store: &Store, rel: &str) {
    if let Ok(root) = store.root().to_file_path() {
        let _ = std::fs::remove_dir(root.join(rel));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn listed(keys: &[&str]) -> BTreeMap<String, String> {
        keys.iter().map(|k| (k.to_string(), "sha".into())).collect()
    }

    #[test]
    fn a_grpo_run_is_read_from_the_generation_its_manifest_lists() {
        assert_eq!(generation_dir(3), "gen-000003");
        let m = listed(&["gen-000003/model.safetensors", "gen-000003/updates.json"]);
        assert_eq!(generation_of(&m), Ok(3));
        assert_eq!(
            file_of(GRPO_KIND, &m, "model.safetensors").unwrap(),
            "gen-000003/model.safetensors"
        );
        // Before generations, a GRPO run's files were at the top of its folder.
        let flat = listed(&["model.safetensors", "updates.json"]);
        assert_eq!(generation_of(&flat), Ok(0));
        assert_eq!(
            file_of(GRPO_KIND, &flat, "model.safetensors").unwrap(),
            "model.safetensors"
        );
    }

    #[test]
    fn a_plain_training_run_is_read_from_the_top_of_its_folder() {
        let m = listed(&["model.safetensors", "curves.png"]);
        assert_eq!(
            file_of("train", &m, "model.safetensors").unwrap(),
            "model.safetensors"
        );
    }

    #[test]
    fn a_manifest_of_mixed_or_unknown_folders_is_refused() {
        let mixed = listed(&[
            "gen-000001/last.safetensors",
            "gen-000002/model.safetensors",
        ]);
        let err = generation_of(&mixed).unwrap_err().to_string();
        assert!(err.contains("several checkpoint generations"), "{err}");
        let odd = listed(&["other/model.safetensors"]);
        let err = file_of(GRPO_KIND, &odd, "model.safetensors")
            .unwrap_err()
            .to_string();
        assert!(err.contains("`other/model.safetensors`"), "{err}");
        assert!(generation_of(&listed(&["gen-000000/x"])).is_err());
    }
}
