//! The latent forward model, a world model for deployment: an MLP that maps f_t
//! to f_{t+1} (residual, in the bank's standardised feature space), trained on a
//! bank's training transitions and validated on its validation ones
//! (`raidstore train --model forward`). Stored as a run like the heads are.

use crate::checkpoint::f32_safetensors;
use crate::error::TrainError;
use crate::trainer::{adamw, cosine_lr};
use raid_bank::{load, resolve, Bank};
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::run_dir;
use raid_schemas::run::{RunBank, RunMetrics, RunRetrieval, RunTiming, RUN_FORMAT};
use raid_schemas::RunManifest;
use raid_store::Store;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;
use tch::nn::{self, Module, VarStore};
use tch::{Device, Kind, Tensor};

/// The model name of forward-model runs.
pub const FORWARD: &str = "forward";
/// The checkpoint file of a forward-model run.
pub const FORWARD_CHECKPOINT: &str = "forward.safetensors";
/// The metadata key of the checkpoint.
const META_KEY: &str = "raidstore_forward";

/// How a forward model is trained.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForwardConfig {
    /// Passes over the training transitions.
    pub epochs: usize,
    /// Transitions per step.
    pub batch: usize,
    /// Peak learning rate (cosine-annealed).
    pub lr: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Hidden width.
    pub hidden: usize,
    /// Gradient-norm clip.
    pub grad_clip: f64,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
}

impl Default for ForwardConfig {
    fn default() -> Self {
        ForwardConfig {
            epochs: 100,
            batch: 256,
            lr: 1e-3,
            weight_decay: 1e-4,
            hidden: 512,
            grad_clip: 1.0,
            seed: 42,
        }
    }
}

/// What a forward checkpoint says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ForwardMeta {
    /// Feature width.
    pub feat_dim: usize,
    /// Encoder of the features.
    pub encoder_id: String,
    /// Bank trained on.
    pub bank_id: String,
    /// The training configuration.
    pub config: ForwardConfig,
    /// Epoch of the weights.
    pub best_epoch: usize,
}

/// The network: `x + MLP(x)` on standardised features.
#[derive(Debug)]
struct Net {
    layers: nn::Sequential,
}

impl Net {
    fn new(p: &nn::Path, dim: usize, hidden: usize) -> Net {
        let (d, h) = (dim as i64, hidden as i64);
        let layers = nn::seq()
            .add(nn::linear(p / "l1", d, h, Default::default()))
            .add(nn::layer_norm(p / "n1", vec![h], Default::default()))
            .add_fn(|x| x.relu())
            .add(nn::linear(p / "l2", h, h, Default::default()))
            .add(nn::layer_norm(p / "n2", vec![h], Default::default()))
            .add_fn(|x| x.relu())
            .add(nn::linear(p / "l3", h, d, Default::default()));
        Net { layers }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        x + self.layers.forward(x)
    }
}

/// A trained forward model, ready to predict.
#[derive(Debug)]
pub struct ForwardModel {
    meta: ForwardMeta,
    vs: VarStore,
    net: Net,
    mean: Tensor,
    std: Tensor,
}

impl ForwardModel {
    /// Loads forward-model run `run_id` from the store.
    pub async fn load(store: &Store, run_id: &str) -> Result<ForwardModel, TrainError> {
        let (bytes, path) = Self::fetch(store, run_id).await?;
        Self::from_bytes(&bytes, &path)
    }

    /// The checkpoint bytes of forward-model run `run_id` (checked against its
    /// manifest) and their path, for loading once per thread.
    pub async fn fetch(store: &Store, run_id: &str) -> Result<(Vec<u8>, String), TrainError> {
        let path = format!("{}/{FORWARD_CHECKPOINT}", run_dir(run_id));
        let bad = |reason: String| TrainError::Checkpoint {
            path: path.clone(),
            reason,
        };
        let manifest = store
            .run_manifest(run_id)
            .await?
            .ok_or_else(|| bad(format!("no finished run `{run_id}`")))?;
        if manifest.model != FORWARD {
            return Err(bad(format!(
                "run {run_id} is a `{}` run, not a forward model (train one with `raidstore train --model forward`)",
                manifest.model
            )));
        }
        let bytes = store
            .get_object(&path)
            .await?
            .ok_or_else(|| bad("missing".into()))?;
        if manifest.files.get(FORWARD_CHECKPOINT) != Some(&sha256_hex(&bytes)) {
            return Err(bad("does not hash to what the run manifest lists".into()));
        }
        Ok((bytes, path))
    }

    /// Reads a checkpoint written by [`ForwardModel::to_bytes`].
    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<ForwardModel, TrainError> {
        let bad = |reason: String| TrainError::Checkpoint {
            path: path.into(),
            reason,
        };
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| TrainError::CheckpointHeader {
                path: path.into(),
                error: Box::new(e),
            })?;
        let meta: ForwardMeta = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(META_KEY))
            .ok_or_else(|| bad("not a forward-model checkpoint".into()))
            .and_then(|j| {
                serde_json::from_str(j).map_err(|error| TrainError::CheckpointMeta {
                    path: path.into(),
                    error,
                })
            })?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| TrainError::CheckpointTensors {
            path: path.into(),
            error: Box::new(e),
        })?;
        let vs = VarStore::new(Device::Cpu);
        let net = Net::new(&vs.root(), meta.feat_dim, meta.config.hidden);
        let tensor = |name: &str| -> Result<Tensor, TrainError> {
            let v = st
                .tensor(name)
                .map_err(|_| bad(format!("missing tensor `{name}`")))?;
            if v.dtype() != Dtype::F32 {
                return Err(bad(format!("tensor `{name}` is not F32")));
            }
            let shape: Vec<i64> = v.shape().iter().map(|d| *d as i64).collect();
            Ok(Tensor::from_data_size(v.data(), &shape, Kind::Float))
        };
        tch::no_grad(|| -> Result<(), TrainError> {
            for (name, var) in vs.variables() {
                let t = tensor(&name)?;
                if t.size() != var.size() {
                    return Err(bad(format!("tensor `{name}` has the wrong shape")));
                }
                var.shallow_clone().copy_(&t);
            }
            Ok(())
        })?;
        Ok(ForwardModel {
            mean: tensor("norm.feat_mean")?,
            std: tensor("norm.feat_std")?,
            meta,
            vs,
            net,
        })
    }

    /// The checkpoint bytes (tensors in name order: deterministic).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut named: BTreeMap<String, Tensor> = self.vs.variables().into_iter().collect();
        named.insert("norm.feat_mean".into(), self.mean.shallow_clone());
        named.insert("norm.feat_std".into(), self.std.shallow_clone());
        let tensors = named
            .into_iter()
            .map(|(n, t)| {
                let shape = t.size().iter().map(|d| *d as usize).collect();
                let v = Vec::<f32>::try_from(t.flatten(0, -1)).expect("f32 tensor");
                (n, (shape, v))
            })
            .collect();
        let meta = serde_json::to_string(&self.meta).expect("meta serialises");
        f32_safetensors(&tensors, META_KEY, meta)
    }

    /// The encoder of the features it was trained on.
    pub fn encoder_id(&self) -> &str {
        &self.meta.encoder_id
    }

    /// Feature width.
    pub fn feat_dim(&self) -> usize {
        self.meta.feat_dim
    }

    /// Predicted f_{t+1} for `f_t` (n x feat_dim, row-major).
    pub fn predict(&self, f_t: &[f32]) -> Result<Vec<f32>, TrainError> {
        let d = self.meta.feat_dim;
        if d == 0 || !f_t.len().is_multiple_of(d) {
            return Err(TrainError::Checkpoint {
                path: "forward model".into(),
                reason: format!("input of {} values is not n x {d}", f_t.len()),
            });
        }
        let n = (f_t.len() / d) as i64;
        let x = Tensor::from_slice(f_t).reshape([n, d as i64]);
        let y = tch::no_grad(|| {
            let z = (x - &self.mean) / &self.std;
            self.net.forward(&z) * &self.std + &self.mean
        });
        Ok(Vec::<f32>::try_from(y.flatten(0, -1)).expect("f32 tensor"))
    }
}

/// Rows of one split as (f_t, f_next) tensors.
fn split(bank: &Bank, train: bool) -> (Tensor, Tensor) {
    let p = &bank.payload;
    let d = p.feat_dim;
    let rows: Vec<usize> = (0..p.len()).filter(|r| p.train[*r] == train).collect();
    let pick = |v: &[f32]| -> Tensor {
        let flat: Vec<f32> = rows
            .iter()
            .flat_map(|r| v[r * d..(r + 1) * d].iter().copied())
            .collect();
        Tensor::from_slice(&flat).reshape([rows.len() as i64, d as i64])
    };
    (pick(&p.feat_t), pick(&p.feat_next))
}

/// Mean squared error of `pred` against `y`, over every value.
fn mse(pred: &Tensor, y: &Tensor) -> f64 {
    (pred - y).square().mean(Kind::Double).double_value(&[])
}

/// The numbers of one trained forward model.
#[derive(Debug, Clone, Serialize)]
pub struct ForwardReport {
    /// The run's manifest.
    pub manifest: RunManifest,
    /// Validation MSE of copying f_t as f_{t+1} (standardised): the bar to beat.
    pub copy_val_mse: f64,
}

impl ForwardReport {
    /// Human summary.
    pub fn summary(&self) -> String {
        let m = &self.manifest;
        format!(
            "run {}: forward model on bank {}@{}: val MSE {:.4} at epoch {}/{} (copying f_t scores {:.4}); {} train / {} val transitions; {:.1} s\nfiles: {}/",
            m.id,
            m.bank.name,
            raid_schemas::short_id(m.bank.id.as_str()),
            m.metrics.best_val_mse,
            m.metrics.best_epoch,
            m.metrics.epochs,
            self.copy_val_mse,
            m.metrics.train_transitions,
            m.metrics.val_transitions,
            m.wall_seconds,
            run_dir(m.id.as_str())
        )
    }
}

/// Both splits, standardised with the training f_t's statistics.
struct Standardised {
    xt: Tensor,
    yt: Tensor,
    xv: Tensor,
    yv: Tensor,
}

/// What the epochs produced; the best weights are back in the variables.
struct Fit {
    best_epoch: usize,
    best_val: f64,
    final_train: f64,
    curves: Vec<serde_json::Value>,
}

/// AdamW with a cosine schedule and clipping for `c.epochs`, keeping (and
/// restoring) the weights of the best validation epoch.
fn fit(
    vs: &VarStore,
    net: &Net,
    data: &Standardised,
    c: &ForwardConfig,
) -> Result<Fit, TrainError> {
    let mut opt = adamw(vs, c.lr, c.weight_decay)?;
    let mut rng = ChaCha8Rng::seed_from_u64(c.seed);
    let mut order: Vec<i64> = (0..data.xt.size()[0]).collect();
    let mut curves = Vec::new();
    let mut best: Option<(usize, f64)> = None;
    let mut best_weights: Vec<(String, Tensor)> = Vec::new();
    let mut final_train = f64::NAN;
    for epoch in 0..c.epochs {
        opt.set_lr(cosine_lr(c.lr, epoch, c.epochs));
        order.shuffle(&mut rng);
        let (mut sum, mut batches) = (0.0, 0);
        for chunk in order.chunks(c.batch.max(1)) {
            let idx = Tensor::from_slice(chunk);
            let pred = net.forward(&data.xt.index_select(0, &idx));
            let loss = (pred - data.yt.index_select(0, &idx))
                .square()
                .mean(Kind::Float);
            opt.backward_step_clip_norm(&loss, c.grad_clip);
            sum += loss.double_value(&[]);
            batches += 1;
        }
        final_train = sum / batches.max(1) as f64;
        if !final_train.is_finite() {
            return Err(TrainError::Diverged {
                epoch: epoch + 1,
                loss: final_train,
            });
        }
        let val = tch::no_grad(|| mse(&net.forward(&data.xv), &data.yv));
        curves.push(
            serde_json::json!({"epoch": epoch + 1, "train_mse": final_train, "val_mse": val}),
        );
        if best.is_none_or(|b| val < b.1) {
            best = Some((epoch + 1, val));
            best_weights = vs
                .variables()
                .into_iter()
                .map(|(n, t)| (n, t.detach().copy()))
                .collect();
        }
    }
    let (best_epoch, best_val) = best.ok_or(TrainError::NoTrainTransitions)?;
    tch::no_grad(|| {
        let vars = vs.variables();
        for (n, t) in &best_weights {
            vars[n].shallow_clone().copy_(t);
        }
    });
    Ok(Fit {
        best_epoch,
        best_val,
        final_train,
        curves,
    })
}

/// Trains a forward model on the bank `reference` resolves to and records the run.
pub async fn train_forward_run(
    store: &Store,
    reference: &str,
    c: &ForwardConfig,
) -> Result<ForwardReport, TrainError> {
    let started = Instant::now();
    let r = resolve(store, reference).await?;
    let bank = load(store, &r.name, &r.id).await?;
    let (xt, yt) = split(&bank, true);
    let (xv, yv) = split(&bank, false);
    let (nt, nv) = (xt.size()[0], xv.size()[0]);
    if nt == 0 {
        return Err(TrainError::NoTrainTransitions);
    }
    if nv == 0 {
        return Err(TrainError::NoValTransitions);
    }
    tch::manual_seed(c.seed as i64);
    let d = bank.payload.feat_dim;
    let mean = xt.mean_dim(0, false, Kind::Float);
    let std = xt.std_dim(0, false, false).clamp_min(1e-6);
    let z = |t: &Tensor| (t - &mean) / &std;
    let (xt, yt, xv, yv) = (z(&xt), z(&yt), z(&xv), z(&yv));
    let copy_val_mse = mse(&xv, &yv);
    let vs = VarStore::new(Device::Cpu);
    let net = Net::new(&vs.root(), d, c.hidden);
    let data = Standardised { xt, yt, xv, yv };
    let fit = fit(&vs, &net, &data, c)?;
    let model = ForwardModel {
        meta: ForwardMeta {
            feat_dim: d,
            encoder_id: bank.manifest.encoder_id.to_string(),
            bank_id: bank.manifest.id.to_string(),
            config: c.clone(),
            best_epoch: fit.best_epoch,
        },
        vs,
        net,
        mean,
        std,
    };
    let files = vec![
        (FORWARD_CHECKPOINT, model.to_bytes()),
        (
            "curves.json",
            serde_json::to_vec_pretty(&fit.curves).expect("curves serialise"),
        ),
    ];
    let metrics = RunMetrics {
        best_epoch: fit.best_epoch,
        best_val_mse: fit.best_val,
        val_mse_per_dim: Vec::new(),
        final_train_mse: fit.final_train,
        final_val_mse: fit
            .curves
            .last()
            .and_then(|c| c["val_mse"].as_f64())
            .unwrap_or(fit.best_val),
        epochs: c.epochs,
        train_transitions: nt as usize,
        val_transitions: nv as usize,
    };
    let manifest = publish(store, reference, &bank, c, metrics, files, started).await?;
    Ok(ForwardReport {
        manifest,
        copy_val_mse,
    })
}

/// Writes the run folder, manifest last.
async fn publish(
    store: &Store,
    reference: &str,
    bank: &Bank,
    c: &ForwardConfig,
    metrics: RunMetrics,
    files: Vec<(&'static str, Vec<u8>)>,
    started: Instant,
) -> Result<RunManifest, TrainError> {
    let m = &bank.manifest;
    let config = serde_json::to_value(c).expect("config serialises");
    let id = crate::run::unique_run_id(FORWARD, m.id.as_str(), &config.to_string());
    crate::run::publish_run(store, &id, files, |hashes| RunManifest {
        format: RUN_FORMAT,
        id: id.clone(),
        kind: "train".into(),
        created_at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
        raidstore_version: env!("CARGO_PKG_VERSION").into(),
        device: "cpu".into(),
        model: FORWARD.into(),
        seed: c.seed,
        bank: RunBank::pinned(reference, m),
        config,
        metrics,
        retrieval: RunRetrieval::default(),
        wall_seconds: started.elapsed().as_secs_f64(),
        timing: RunTiming {
            torch_threads: tch::get_num_threads() as i64,
            ..Default::default()
        },
        files: hashes,
        grpo: None,
    })
    .await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checkpoint_round_trip_predicts_the_same() {
        tch::manual_seed(3);
        let vs = VarStore::new(Device::Cpu);
        let d = 5;
        let model = ForwardModel {
            meta: ForwardMeta {
                feat_dim: d,
                encoder_id: "enc".into(),
                bank_id: "b".into(),
                config: ForwardConfig {
                    hidden: 8,
                    ..Default::default()
                },
                best_epoch: 1,
            },
            net: Net::new(&vs.root(), d, 8),
            vs,
            mean: Tensor::from_slice(&[0.5f32; 5]),
            std: Tensor::from_slice(&[2.0f32; 5]),
        };
        let bytes = model.to_bytes();
        assert_eq!(bytes, model.to_bytes());
        let back = ForwardModel::from_bytes(&bytes, "f.safetensors").unwrap();
        let f: Vec<f32> = (0..10).map(|i| i as f32 * 0.1).collect();
        assert_eq!(model.predict(&f).unwrap(), back.predict(&f).unwrap());
        assert_eq!(back.predict(&f).unwrap().len(), 10);
        assert!(model.predict(&f[..3]).is_err());
    }
}
