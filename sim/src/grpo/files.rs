//! The files of a GRPO run folder: checkpoints (the head checkpoint format, so
//! `raidstore eval` takes a GRPO run like any other), the optimizer state, the
//! per-update log and curves — and reading them back for `--resume`.
//!
//! Each checkpoint is one generation: its files go to a folder of their own,
//! `runs/<id>/gen-<n>/`, then the manifest that lists them (by path inside the run
//! folder) replaces the previous one, and only then are the previous generation's
//! files removed. A crash at any point leaves a manifest whose files are all there;
//! readers follow the manifest to its generation ([`current_file`]).

use crate::grpo::job::{files, RunState, UpdateRecord, GRPO_KIND};
use crate::grpo::learner::{Learner, Tensors};
use crate::grpo::GrpoError;
use crate::policy::PolicySource;
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::run_dir;
use raid_schemas::RunManifest;
use raid_store::Store;
use raid_train::checkpoint::{f32_safetensors, Checkpoint};
use raid_train::plots::{line_chart, SweepLine};
use safetensors::tensor::{Dtype, SafeTensors};
use std::collections::BTreeMap;

/// Metadata key of the optimizer file.
const OPTIMIZER_KEY: &str = "raidstore_grpo_optimizer";
/// Prefix of a generation's folder inside the run folder.
const GENERATION_PREFIX: &str = "gen-";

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
pub fn generation(m: &RunManifest) -> Result<u64, String> {
    generation_of(&m.files)
}

/// Where file `name` of run `m` lies inside its run folder: for a GRPO run, in the
/// generation its manifest lists; for any other run, at the top (`name` itself).
pub fn current_file(m: &RunManifest, name: &str) -> Result<String, String> {
    file_of(&m.kind, &m.files, name)
}

/// [`current_file`] of a run of `kind` whose manifest lists `listed`.
fn file_of(kind: &str, listed: &BTreeMap<String, String>, name: &str) -> Result<String, String> {
    if kind != GRPO_KIND {
        return Ok(name.to_string());
    }
    Ok(generation_file(generation_of(listed)?, name))
}

/// [`generation`] of a manifest that lists `listed`.
fn generation_of(listed: &BTreeMap<String, String>) -> Result<u64, String> {
    let mut found = std::collections::BTreeSet::new();
    for key in listed.keys() {
        let n = match key.split_once('/') {
            None => 0,
            Some((dir, _)) => dir
                .strip_prefix(GENERATION_PREFIX)
                .and_then(|n| n.parse::<u64>().ok())
                .filter(|n| *n > 0)
                .ok_or_else(|| {
                    format!("the manifest lists `{key}`, outside any checkpoint generation")
                })?,
        };
        found.insert(n);
    }
    match found.len() {
        0 | 1 => Ok(found.first().copied().unwrap_or(0)),
        _ => Err(format!(
            "the manifest lists files of several checkpoint generations: {found:?}"
        )),
    }
}

/// The folder's files in writing order (the manifest comes after them).
pub(crate) fn run_files(
    state: &RunState,
    source: &PolicySource,
    learner: &Learner,
) -> Result<Vec<(&'static str, Vec<u8>)>, GrpoError> {
    let last = learner.weights();
    let checkpoint = |weights: &Tensors| {
        let mut ck = source.checkpoint.clone();
        for (name, t) in weights {
            ck.tensors.insert(name.clone(), t.clone());
        }
        ck.to_bytes()
    };
    let (best_reward, best_success) = state.bests();
    let log = state.log();
    let meta = serde_json::json!({ "updates_done": log.len() }).to_string();
    let mut out = vec![
        (files::BEST_REWARD, checkpoint(best_reward.unwrap_or(&last))),
        (
            files::BEST_SUCCESS,
            checkpoint(best_success.unwrap_or(&last)),
        ),
        (files::LAST, checkpoint(&last)),
        (
            files::OPTIMIZER,
            f32_safetensors(&learner.optimizer_state(), OPTIMIZER_KEY, meta),
        ),
        (
            files::LOG,
            serde_json::to_vec_pretty(log).expect("log serialises"),
        ),
    ];
    out.extend(curves(state.id().as_str(), log)?);
    Ok(out)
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

/// Reward, success and KL per update (skipped updates left out).
fn curves(id: &str, log: &[UpdateRecord]) -> Result<Vec<(&'static str, Vec<u8>)>, GrpoError> {
    let ran: Vec<&UpdateRecord> = log.iter().filter(|r| r.skipped.is_none()).collect();
    let line = |label: &str, f: &dyn Fn(&UpdateRecord) -> f64| SweepLine {
        label: label.into(),
        points: ran.iter().map(|r| (r.update as f64, f(r), 0.0)).collect(),
        dashed: false,
    };
    let x = "update";
    Ok(vec![
        (
            files::REWARD_PNG,
            line_chart(
                files::REWARD_PNG,
                &format!("GRPO {id}: group return"),
                (x, "return"),
                &[
                    line("mean", &|r| r.mean_reward),
                    line("max", &|r| r.max_reward),
                ],
            )?,
        ),
        (
            files::SUCCESS_PNG,
            line_chart(
                files::SUCCESS_PNG,
                &format!("GRPO {id}: group success rate"),
                (x, "success rate"),
                &[line("success", &|r| r.success_rate)],
            )?,
        ),
        (
            files::KL_PNG,
            line_chart(
                files::KL_PNG,
                &format!("GRPO {id}: KL(pi || pi_ref), closed form, mean over states"),
                (x, "KL"),
                &[line("KL", &|r| r.kl)],
            )?,
        ),
    ])
}

/// What `--resume` reads back.
pub(crate) struct SavedState {
    /// The checkpoint generation it was read from.
    pub generation: u64,
    /// Weights after the last update.
    pub last: Tensors,
    /// Adam state.
    pub optimizer: Tensors,
    /// Weights of the best mean reward.
    pub best_reward: Tensors,
    /// Weights of the best success rate.
    pub best_success: Tensors,
    /// The log so far.
    pub log: Vec<UpdateRecord>,
}

/// Reads run `id`'s state from the generation its manifest lists, checking every
/// file against the manifest's sha256.
pub(crate) async fn read_state(
    store: &Store,
    id: &str,
    m: &RunManifest,
) -> Result<SavedState, GrpoError> {
    let dir = run_dir(id);
    let generation = generation(m).map_err(|e| GrpoError::Resume(format!("run {id}: {e}")))?;
    let read = |name: &'static str| {
        let dir = dir.clone();
        async move {
            let key = generation_file(generation, name);
            let path = format!("{dir}/{key}");
            let bytes = store
                .get_object(&path)
                .await?
                .ok_or_else(|| GrpoError::Resume(format!("{path} is missing")))?;
            if m.files.get(&key) != Some(&sha256_hex(&bytes)) {
                return Err(GrpoError::Resume(format!(
                    "{path} does not hash to what the manifest lists"
                )));
            }
            Ok::<_, GrpoError>((path, bytes))
        }
    };
    let weights = |(path, bytes): (String, Vec<u8>)| -> Result<Tensors, GrpoError> {
        Ok(Checkpoint::from_bytes(&bytes, &path)?.tensors)
    };
    let (opt_path, opt) = read(files::OPTIMIZER).await?;
    let (_, log) = read(files::LOG).await?;
    Ok(SavedState {
        generation,
        last: weights(read(files::LAST).await?)?,
        best_reward: weights(read(files::BEST_REWARD).await?)?,
        best_success: weights(read(files::BEST_SUCCESS).await?)?,
        optimizer: f32_tensors(&opt, &opt_path)?,
        log: serde_json::from_slice(&log)
            .map_err(|e| GrpoError::Resume(format!("{}: {e}", files::LOG)))?,
    })
}

/// Every f32 tensor of a safetensors file.
fn f32_tensors(bytes: &[u8], path: &str) -> Result<Tensors, GrpoError> {
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| GrpoError::Resume(format!("{path}: {e:?}")))?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(GrpoError::Resume(format!("{path}: `{name}` is not F32")));
        }
        let values = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.insert(name, (view.shape().to_vec(), values));
    }
    Ok(out)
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
        let err = generation_of(&mixed).unwrap_err();
        assert!(err.contains("several checkpoint generations"), "{err}");
        let odd = listed(&["other/model.safetensors"]);
        let err = file_of(GRPO_KIND, &odd, "model.safetensors").unwrap_err();
        assert!(err.contains("`other/model.safetensors`"), "{err}");
        assert!(generation_of(&listed(&["gen-000000/x"])).is_err());
    }
}
