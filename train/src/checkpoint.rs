//! Checkpoints: one safetensors file with the weights, the input standardisation,
//! the action statistics and (in its metadata) the config and provenance — enough
//! to predict actions without the store.
//!
//! Bytes are deterministic: tensors are ordered by name and the metadata is a
//! single key holding canonical JSON.

use crate::config::TrainConfig;
use crate::data::A;
use crate::error::TrainError;
use crate::model::{NeighbourSlices, Policy, Retrieved, Standardisation};
use raid_schemas::short_id;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Version of the checkpoint layout.
pub const CHECKPOINT_FORMAT: u32 = 1;
/// The metadata key holding [`CheckpointMeta`] as JSON.
const META_KEY: &str = "raidstore";
/// Tensor names of the action statistics.
const ACTION_MEAN: &str = "norm.action_mean";
const ACTION_STD: &str = "norm.action_std";

/// What a checkpoint says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Layout version ([`CHECKPOINT_FORMAT`]).
    pub format: u32,
    /// The training configuration (model included).
    pub config: TrainConfig,
    /// Width of each feature (inputs are `concat(f_t, f_next)`, twice that).
    pub feat_dim: usize,
    /// Bank snapshot trained on.
    pub bank_id: String,
    /// Encoder of the features the model expects.
    pub encoder_id: String,
    /// The bank's protocol.
    pub protocol: String,
    /// Action alignment of the training transitions.
    pub alignment: String,
    /// Epoch of the weights.
    pub best_epoch: usize,
}

/// Named f32 tensors, ordered by name: name → (shape, row-major values). The
/// tensors of a checkpoint, and of anything else saved as f32 safetensors.
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// A loaded checkpoint: its metadata and every tensor (f32, row-major).
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// Metadata.
    pub meta: CheckpointMeta,
    /// Tensors by name: shape and values.
    pub tensors: Tensors,
}

fn f32_values(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.to_device(Device::Cpu).to_kind(Kind::Float).flatten(0, -1))
        .expect("f32 tensor")
}

/// f32 `tensors` (name → shape, values; serialised in name order, so the bytes
/// are deterministic) as safetensors, with `meta` under metadata key `key`.
pub fn f32_safetensors(tensors: &Tensors, key: &str, meta: String) -> Vec<u8> {
    let bytes: Vec<(&String, Vec<u8>, &Vec<usize>)> = tensors
        .iter()
        .map(|(n, (shape, v))| (n, v.iter().flat_map(|x| x.to_le_bytes()).collect(), shape))
        .collect();
    let views: Vec<(&str, TensorView)> = bytes
        .iter()
        .map(|(n, b, shape)| {
            let view = TensorView::new(Dtype::F32, shape.to_vec(), b).expect("consistent view");
            (n.as_str(), view)
        })
        .collect();
    let info = Some(HashMap::from([(key.to_string(), meta)]));
    safetensors::tensor::serialize(views, &info).expect("serialise")
}

impl Checkpoint {
    /// A checkpoint of `vs`'s variables plus the action statistics.
    pub fn capture(
        meta: CheckpointMeta,
        vs: &VarStore,
        action_mean: &[f32],
        action_std: &[f32],
    ) -> Checkpoint {
        let mut tensors: Tensors = vs
            .variables()
            .into_iter()
            .map(|(name, t)| {
                let shape = t.size().iter().map(|d| *d as usize).collect();
                (name, (shape, f32_values(&t)))
            })
            .collect();
        tensors.insert(ACTION_MEAN.into(), (vec![A], action_mean.to_vec()));
        tensors.insert(ACTION_STD.into(), (vec![A], action_std.to_vec()));
        Checkpoint { meta, tensors }
    }

    /// The safetensors bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let meta = serde_json::to_string(&self.meta).expect("meta serialises");
        f32_safetensors(&self.tensors, META_KEY, meta)
    }

    /// Reads a checkpoint; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &str) -> Result<Checkpoint, TrainError> {
        let bad = |reason: String| TrainError::Checkpoint {
            path: path.into(),
            reason,
        };
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e:?}")))?;
        let meta_json = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(META_KEY))
            .ok_or_else(|| {
                bad(format!(
                    "no `{META_KEY}` metadata: not a raidstore checkpoint"
                ))
            })?;
        let meta: CheckpointMeta =
            serde_json::from_str(meta_json).map_err(|e| bad(format!("metadata: {e}")))?;
        if meta.format != CHECKPOINT_FORMAT {
            return Err(bad(format!(
                "format {} (this raidstore reads {CHECKPOINT_FORMAT})",
                meta.format
            )));
        }
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| bad(format!("not a safetensors file: {e:?}")))?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(bad(format!(
                    "tensor `{name}` is {:?}, not F32",
                    view.dtype()
                )));
            }
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            tensors.insert(name, (view.shape().to_vec(), values));
        }
        for n in [ACTION_MEAN, ACTION_STD] {
            if tensors.get(n).map(|t| t.1.len()) != Some(A) {
                return Err(bad(format!("no 7-value tensor `{n}`")));
            }
        }
        Ok(Checkpoint { meta, tensors })
    }

    /// The action statistics (mean, std used) that undo the z-scoring.
    pub fn action_stats(&self) -> (&[f32], &[f32]) {
        (&self.tensors[ACTION_MEAN].1, &self.tensors[ACTION_STD].1)
    }

    /// The predictor with the checkpoint's weights, on `device`. Every variable of
    /// the model must be present with its shape, and nothing else may be.
    pub fn policy(&self, device: Device) -> Result<(VarStore, Policy), TrainError> {
        let bad = |reason: String| TrainError::Checkpoint {
            path: format!("bank {}", short_id(&self.meta.bank_id)),
            reason,
        };
        let in_dim = 2 * self.meta.feat_dim;
        let vs = VarStore::new(device);
        let policy = Policy::new(
            &vs.root(),
            in_dim,
            &self.meta.config,
            &Standardisation::identity(in_dim),
        );
        let vars = vs.variables();
        for name in vars.keys() {
            if !self.tensors.contains_key(name) {
                return Err(bad(format!("missing tensor `{name}`")));
            }
        }
        for name in self.tensors.keys() {
            if !vars.contains_key(name) && name != ACTION_MEAN && name != ACTION_STD {
                return Err(bad(format!("unexpected tensor `{name}`")));
            }
        }
        tch::no_grad(|| -> Result<(), TrainError> {
            for (name, var) in &vars {
                let (shape, values) = &self.tensors[name];
                let want: Vec<usize> = var.size().iter().map(|d| *d as usize).collect();
                if *shape != want {
                    return Err(bad(format!(
                        "tensor `{name}` has shape {shape:?}, the model needs {want:?}"
                    )));
                }
                let mut v = var.shallow_clone();
                v.copy_(
                    &Tensor::from_slice(values)
                        .reshape(var.size())
                        .to_device(device),
                );
            }
            Ok(())
        })?;
        Ok((vs, policy))
    }

    /// Raw 7-D actions for transitions (`f_t`, `f_next`: n x feat_dim each) and
    /// their neighbours: z-scored actions (n x k x 7), similarities and validity
    /// (n x k).
    pub fn predict(
        &self,
        policy: &Policy,
        f_t: &[f32],
        f_next: &[f32],
        nb: NeighbourSlices<'_>,
    ) -> Result<Vec<f32>, TrainError> {
        let d = self.meta.feat_dim;
        let n = f_t.len() / d.max(1);
        let k = self.meta.config.k;
        if f_t.len() != n * d
            || f_next.len() != n * d
            || nb.actions.len() != n * k * A
            || nb.valid.len() != n * k
            || nb.sims.len() != n * k
        {
            return Err(TrainError::PredictShape {
                f_t: f_t.len(),
                f_next: f_next.len(),
                actions: nb.actions.len(),
                sims: nb.sims.len(),
                flags: nb.valid.len(),
                n,
                feat_dim: d,
                k,
            });
        }
        let x: Vec<f32> = (0..n)
            .flat_map(|i| {
                f_t[i * d..(i + 1) * d]
                    .iter()
                    .chain(&f_next[i * d..(i + 1) * d])
                    .copied()
            })
            .collect();
        let z = tch::no_grad(|| {
            policy.forward(
                &Tensor::from_slice(&x).reshape([n as i64, 2 * d as i64]),
                &Retrieved::from_slices(k, nb, Device::Cpu),
                false,
            )
        });
        let z = f32_values(&z);
        let (mean, std) = self.action_stats();
        Ok(z.iter()
            .enumerate()
            .map(|(i, v)| v * std[i % A] + mean[i % A])
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelKind;

    fn meta(c: TrainConfig) -> CheckpointMeta {
        CheckpointMeta {
            format: CHECKPOINT_FORMAT,
            config: c,
            feat_dim: 3,
            bank_id: "ab".repeat(32),
            encoder_id: "enc".into(),
            protocol: "honest".into(),
            alignment: "next".into(),
            best_epoch: 4,
        }
    }

    #[test]
    fn round_trip_predicts_the_same_and_bytes_are_stable() {
        for model in [ModelKind::Raid, ModelKind::RaidSa] {
            let c = TrainConfig {
                model,
                hidden: 8,
                attn_dim: 4,
                ..Default::default()
            };
            tch::manual_seed(7);
            let vs = VarStore::new(Device::Cpu);
            let norm = Standardisation {
                input_mean: vec![0.5; 6],
                input_std: vec![2.0; 6],
                sim_mean: 0.8,
                sim_std: 0.1,
            };
            let policy = Policy::new(&vs.root(), 6, &c, &norm);
            let ck = Checkpoint::capture(meta(c), &vs, &[1.0; 7], &[0.5; 7]);
            let bytes = ck.to_bytes();
            assert_eq!(bytes, ck.to_bytes());
            let back = Checkpoint::from_bytes(&bytes, "x.safetensors").unwrap();
            assert_eq!(back.meta, ck.meta);
            let (_vs2, p2) = back.policy(Device::Cpu).unwrap();
            let f: Vec<f32> = (0..6).map(|i| i as f32 * 0.3).collect();
            let actions: Vec<f32> = (0..42).map(|i| (i as f32 * 0.7).sin()).collect();
            let valid = [true, true, false, true, false, false];
            let sims = [0.9, 0.8, -1.0, 0.7, -1.0, -1.0];
            let nb = NeighbourSlices {
                actions: &actions,
                sims: &sims,
                valid: &valid,
            };
            let a = ck.predict(&policy, &f, &f, nb).unwrap();
            let b = back.predict(&p2, &f, &f, nb).unwrap();
            assert_eq!(a, b, "{model}");
            assert_eq!(a.len(), 14);
            let short = NeighbourSlices {
                sims: &sims[..5],
                ..nb
            };
            let err = back.predict(&p2, &f, &f, short).unwrap_err().to_string();
            assert!(err.contains("5 similarities"), "{err}");
        }
    }

    #[test]
    fn damaged_or_foreign_files_are_refused_by_name() {
        let c = TrainConfig {
            model: ModelKind::Direct,
            hidden: 4,
            ..Default::default()
        };
        let vs = VarStore::new(Device::Cpu);
        let _p = Policy::new(&vs.root(), 6, &c, &Standardisation::identity(6));
        let mut ck = Checkpoint::capture(meta(c), &vs, &[0.0; 7], &[1.0; 7]);
        let bytes = ck.to_bytes();
        let err = Checkpoint::from_bytes(&bytes[..40], "cut.safetensors").unwrap_err();
        assert!(err.to_string().contains("cut.safetensors"), "{err}");
        ck.tensors.remove("direct.trunk.l3.bias");
        let err = ck.policy(Device::Cpu).unwrap_err().to_string();
        assert!(
            err.contains("missing tensor `direct.trunk.l3.bias`"),
            "{err}"
        );
    }
}
