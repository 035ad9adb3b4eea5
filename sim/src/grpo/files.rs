//! The files of a GRPO run folder: checkpoints (the head checkpoint format, so
//! `raidstore eval` takes a GRPO run like any other), the optimizer state, the
//! per-update log and curves — and reading them back for `--resume`.

use crate::grpo::job::{files, RunState, UpdateRecord};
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

/// Reads run `id`'s state, checking every file against the manifest's sha256.
pub(crate) async fn read_state(
    store: &Store,
    id: &str,
    m: &RunManifest,
) -> Result<SavedState, GrpoError> {
    let dir = run_dir(id);
    let read = |name: &'static str| {
        let dir = dir.clone();
        async move {
            let path = format!("{dir}/{name}");
            let bytes = store
                .get_object(&path)
                .await?
                .ok_or_else(|| GrpoError::Resume(format!("{path} is missing")))?;
            if m.files.get(name) != Some(&sha256_hex(&bytes)) {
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
