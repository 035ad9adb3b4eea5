//! Writing a GRPO run's next checkpoint generation (weights, optimizer state,
//! per-update log and curves, then the manifest that makes it current), and
//! reading the current one back for `--resume`. Where each file lies is
//! [`crate::grpo::files`].

use crate::error::{GrpoError, ResumeError};
use crate::grpo::config::GrpoConfig;
use crate::grpo::files::{
    generation, generation_file, remove_previous, BEST_REWARD, BEST_SUCCESS, GRPO_KIND, KL_PNG,
    LAST, LOG, OPTIMIZER, REWARD_PNG, SUCCESS_PNG,
};
use crate::grpo::learner::Learner;
use crate::grpo::state::{RunState, SavedState, UpdateRecord};
use crate::policy::PolicySource;
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{run_dir, RUN_MANIFEST};
use raid_schemas::RunManifest;
use raid_store::Store;
use raid_train::checkpoint::{f32_safetensors, Checkpoint, Tensors};
use raid_train::plots::{line_chart, SweepLine};
use safetensors::tensor::{Dtype, SafeTensors};
use std::collections::BTreeMap;

/// Metadata key of the optimizer file.
const OPTIMIZER_KEY: &str = "raidstore_grpo_optimizer";

/// Writes the next checkpoint generation of `state`'s run: weights, optimizer
/// state, log and curves under new names, then the manifest that lists them (the
/// commit point), then removes the previous generation. A crash anywhere leaves
/// the folder at one whole generation.
pub(crate) async fn write(
    state: &mut RunState,
    store: &Store,
    source: &PolicySource,
    c: &GrpoConfig,
    learner: &Learner,
) -> Result<RunManifest, GrpoError> {
    let out = run_files(state, source, learner)?;
    let mut manifest = state.manifest(source, c);
    let dir = run_dir(state.id.as_str());
    let generation = state.generation + 1;
    for (name, bytes) in out {
        let key = generation_file(generation, name);
        manifest.files.insert(key.clone(), sha256_hex(&bytes));
        store.put_object(&format!("{dir}/{key}"), bytes).await?;
    }
    raid_store::fault::abort_at(raid_store::fault::GRPO_BEFORE_MANIFEST);
    let bytes = serde_json::to_vec_pretty(&manifest).expect("manifest serialises");
    store
        .put_object(&format!("{dir}/{RUN_MANIFEST}"), bytes)
        .await?;
    let previous = state.committed(generation, manifest.files.clone());
    remove_previous(store, &dir, &previous, &manifest.files, generation).await;
    Ok(manifest)
}

/// Loads the state of GRPO run `id` to continue it, refusing a different bank or
/// configuration, and restores `learner` to its last update.
pub(crate) async fn resume(
    store: &Store,
    id: &str,
    c: &GrpoConfig,
    source: &PolicySource,
    learner: &mut Learner,
) -> Result<RunState, GrpoError> {
    let m = store
        .run_manifest(id)
        .await?
        .filter(|m| m.kind == GRPO_KIND)
        .ok_or_else(|| ResumeError::NoRun(id.into()))?;
    if m.bank.id != source.bank.manifest.id {
        return Err(ResumeError::OtherBank {
            run: id.into(),
            saved: m.bank.id.to_string(),
            now: source.bank.manifest.id.to_string(),
        }
        .into());
    }
    let saved: GrpoConfig =
        serde_json::from_value(m.config.clone()).map_err(|error| ResumeError::Config {
            run: id.into(),
            error,
        })?;
    let differences = saved.differences(c);
    if !differences.is_empty() {
        return Err(ResumeError::OtherConfig {
            run: id.into(),
            differences,
        }
        .into());
    }
    let st = read_state(store, id, &m).await?;
    learner.restore(&st.last, &st.optimizer)?;
    Ok(RunState::resumed(m, st))
}

/// The folder's files in writing order (the manifest comes after them).
fn run_files(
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
    let log = &state.log;
    let meta = serde_json::json!({ "updates_done": log.len() }).to_string();
    let mut out = vec![
        (BEST_REWARD, checkpoint(best_reward.unwrap_or(&last))),
        (BEST_SUCCESS, checkpoint(best_success.unwrap_or(&last))),
        (LAST, checkpoint(&last)),
        (
            OPTIMIZER,
            f32_safetensors(&learner.optimizer_state(), OPTIMIZER_KEY, meta),
        ),
        (LOG, serde_json::to_vec_pretty(log).expect("log serialises")),
    ];
    out.extend(curves(state.id.as_str(), log)?);
    Ok(out)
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
            REWARD_PNG,
            line_chart(
                REWARD_PNG,
                &format!("GRPO {id}: group return"),
                (x, "return"),
                &[
                    line("mean", &|r| r.mean_reward),
                    line("max", &|r| r.max_reward),
                ],
            )?,
        ),
        (
            SUCCESS_PNG,
            line_chart(
                SUCCESS_PNG,
                &format!("GRPO {id}: group success rate"),
                (x, "success rate"),
                &[line("success", &|r| r.success_rate)],
            )?,
        ),
        (
            KL_PNG,
            line_chart(
                KL_PNG,
                &format!("GRPO {id}: KL(pi || pi_ref), closed form, mean over states"),
                (x, "KL"),
                &[line("KL", &|r| r.kl)],
            )?,
        ),
    ])
}

/// Reads run `id`'s state from the generation its manifest lists, checking every
/// file against the manifest's sha256.
async fn read_state(store: &Store, id: &str, m: &RunManifest) -> Result<SavedState, GrpoError> {
    let dir = run_dir(id);
    let generation = generation(m).map_err(|error| ResumeError::Generation {
        run: id.into(),
        error,
    })?;
    let read = |name: &'static str| {
        let dir = dir.clone();
        async move {
            let key = generation_file(generation, name);
            let path = format!("{dir}/{key}");
            let Some(bytes) = store.get_object(&path).await? else {
                return Err(ResumeError::Missing(path).into());
            };
            if m.files.get(&key) != Some(&sha256_hex(&bytes)) {
                return Err(ResumeError::Hash(path).into());
            }
            Ok::<_, GrpoError>((path, bytes))
        }
    };
    let weights = |(path, bytes): (String, Vec<u8>)| -> Result<Tensors, GrpoError> {
        Ok(Checkpoint::from_bytes(&bytes, &path)?.tensors)
    };
    let (opt_path, opt) = read(OPTIMIZER).await?;
    let (_, log) = read(LOG).await?;
    Ok(SavedState {
        generation,
        last: weights(read(LAST).await?)?,
        best_reward: weights(read(BEST_REWARD).await?)?,
        best_success: weights(read(BEST_SUCCESS).await?)?,
        optimizer: f32_tensors(&opt, &opt_path)?,
        log: serde_json::from_slice(&log).map_err(|error| ResumeError::Log { error })?,
    })
}

/// Every f32 tensor of a safetensors file.
fn f32_tensors(bytes: &[u8], path: &str) -> Result<Tensors, ResumeError> {
    let st = SafeTensors::deserialize(bytes).map_err(|error| ResumeError::Safetensors {
        path: path.into(),
        error,
    })?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(ResumeError::NotF32 {
                path: path.into(),
                name,
            });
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
