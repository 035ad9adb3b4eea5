//! World models: where the deployment policy's dreamed f_{t+1} comes from.
//! - `knn`: the f_next of the training transition whose f_t is nearest (cosine)
//!   in the pinned bank;
//! - `forward:RUN`: a latent MLP f_t → f_{t+1} trained on a bank
//!   (`raidstore train --model forward`);
//! - `onnx:SPEC`: an ONNX model in the encoder spec format that maps the current
//!   frame to f_{t+1} (e.g. GR-1's forward prediction, re-encoded).

use crate::error::PolicyError;
use raid_bank::retrieval::normalise;
use raid_bank::{Bank, Index};
use raid_features::encoder::encode_frames;
use raid_features::{Device, Encoder, EncoderSpec, Frame, OnnxEncoder};
use raid_store::Store;
use raid_train::forward::ForwardModel;
use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

/// The world model a user names (`--world-model`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WorldModel {
    /// Nearest training f_t in the bank, its f_next.
    Knn,
    /// A forward-model run.
    Forward(String),
    /// An ONNX model given by a spec file.
    Onnx(PathBuf),
}

/// A `--world-model` that is none of `knn`, `forward:RUN`, `onnx:SPEC`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown world model `{0}`: expected knn, forward:RUN or onnx:SPEC")]
pub struct UnknownWorldModel(
    /// The value given.
    pub String,
);

impl FromStr for WorldModel {
    type Err = UnknownWorldModel;
    fn from_str(s: &str) -> Result<Self, UnknownWorldModel> {
        match s.split_once(':') {
            None if s == "knn" => Ok(WorldModel::Knn),
            Some(("forward", run)) if !run.is_empty() => Ok(WorldModel::Forward(run.into())),
            Some(("onnx", spec)) if !spec.is_empty() => Ok(WorldModel::Onnx(spec.into())),
            _ => Err(UnknownWorldModel(s.to_string())),
        }
    }
}

impl fmt::Display for WorldModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WorldModel::Knn => f.write_str("knn"),
            WorldModel::Forward(run) => write!(f, "forward:{run}"),
            WorldModel::Onnx(spec) => write!(f, "onnx:{}", spec.display()),
        }
    }
}

/// A world model loaded once, shared by the threads.
pub enum WorldSource {
    /// The bank's training transitions keyed by unit f_t.
    Knn {
        /// Unit f_t of the training rows.
        index: Index,
        /// f_next of each index row.
        feat_next: Vec<f32>,
        /// Width of each feature (the bank's `feat_dim`).
        dim: usize,
    },
    /// A trained latent forward model's checkpoint (each thread loads its own).
    Forward {
        /// The forward model's safetensors bytes.
        bytes: Vec<u8>,
        /// Where they came from.
        path: String,
    },
    /// An ONNX model's spec (each thread loads its own session).
    Onnx(EncoderSpec),
}

impl WorldSource {
    /// Loads `model` for `bank`, whose features come from encoder `encoder_id`.
    pub async fn load(
        store: &Store,
        model: &WorldModel,
        bank: &Bank,
        encoder_id: &str,
    ) -> Result<WorldSource, PolicyError> {
        let dim = bank.payload.feat_dim;
        match model {
            WorldModel::Knn => knn_source(bank),
            WorldModel::Forward(run) => {
                let (bytes, path) = ForwardModel::fetch(store, run).await?;
                let m = ForwardModel::from_bytes(&bytes, &path)?;
                if m.encoder_id() != encoder_id || m.feat_dim() != dim {
                    return Err(PolicyError::Mismatch {
                        run: run.clone(),
                        bank: bank.manifest.id.to_string(),
                        what: "encoders (of the forward model)",
                        run_value: format!("{} ({}-d)", m.encoder_id(), m.feat_dim()),
                        bank_value: format!("{encoder_id} ({dim}-d)"),
                    });
                }
                Ok(WorldSource::Forward { bytes, path })
            }
            WorldModel::Onnx(path) => {
                let spec = EncoderSpec::load(path)?;
                let probe =
                    OnnxEncoder::load(spec.clone(), &bank.manifest.selection.camera, Device::Cpu)?;
                if probe.info().dim != dim {
                    return Err(PolicyError::Mismatch {
                        run: path.display().to_string(),
                        bank: bank.manifest.id.to_string(),
                        what: "feature widths (of the ONNX world model)",
                        run_value: probe.info().dim.to_string(),
                        bank_value: dim.to_string(),
                    });
                }
                Ok(WorldSource::Onnx(spec))
            }
        }
    }

    /// One thread's dreamer (`camera`: the store camera the ONNX model reads).
    pub fn dreamer(&self, camera: &str) -> Result<Dreamer<'_>, PolicyError> {
        Ok(match self {
            WorldSource::Knn {
                index,
                feat_next,
                dim,
            } => Dreamer::Knn {
                index,
                feat_next,
                dim: *dim,
            },
            WorldSource::Forward { bytes, path } => {
                Dreamer::Forward(Box::new(ForwardModel::from_bytes(bytes, path)?))
            }
            WorldSource::Onnx(spec) => Dreamer::Onnx(Box::new(OnnxEncoder::load(
                spec.clone(),
                camera,
                Device::Cpu,
            )?)),
        })
    }
}

/// The training transitions of `bank`, keyed by unit f_t.
fn knn_source(bank: &Bank) -> Result<WorldSource, PolicyError> {
    let p = &bank.payload;
    let d = p.feat_dim;
    let rows: Vec<usize> = (0..p.len()).filter(|r| p.train[*r]).collect();
    let mut keys = Vec::with_capacity(rows.len() * d);
    let mut feat_next = Vec::with_capacity(rows.len() * d);
    for &r in &rows {
        let mut k = p.feat_t[r * d..(r + 1) * d].to_vec();
        normalise(&mut k);
        keys.extend(k);
        feat_next.extend_from_slice(&p.feat_next[r * d..(r + 1) * d]);
    }
    let actions: Vec<f32> = rows
        .iter()
        .flat_map(|r| p.action_norm[r * 7..(r + 1) * 7].iter().copied())
        .collect();
    let task = rows.iter().map(|r| p.task[*r]).collect();
    // f16 keys, exactly rescored: half the bytes of the per-step scan.
    let index = Index::new(d, keys, vec![0; rows.len()], task, actions)
        .map_err(raid_bank::BankError::from)?
        .with_f16();
    Ok(WorldSource::Knn {
        index,
        feat_next,
        dim: d,
    })
}

/// One thread's world model.
pub enum Dreamer<'a> {
    /// The bank's nearest training f_t.
    Knn {
        /// Unit f_t of the training rows.
        index: &'a Index,
        /// The f_next of each of those rows.
        feat_next: &'a [f32],
        /// Width of each feature (the bank's `feat_dim`).
        dim: usize,
    },
    /// This thread's forward model.
    Forward(Box<ForwardModel>),
    /// An ONNX session of this thread's own.
    Onnx(Box<OnnxEncoder>),
}

impl Dreamer<'_> {
    /// f_{t+1} for the current feature `f_t` and frame.
    pub fn dream(&mut self, f_t: &[f32], frame: &Frame<'_>) -> Result<Vec<f32>, PolicyError> {
        match self {
            Dreamer::Knn {
                index,
                feat_next,
                dim,
            } => {
                let nb = index.search_on(f_t, &[], 1, 1);
                let r = nb.rows[0];
                if r < 0 {
                    return Ok(f_t.to_vec());
                }
                let r = r as usize;
                Ok(feat_next[r * *dim..(r + 1) * *dim].to_vec())
            }
            Dreamer::Forward(m) => Ok(m.predict(f_t)?),
            Dreamer::Onnx(enc) => Ok(encode_frames(enc.as_mut(), std::slice::from_ref(frame))?),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_models_parse_and_print_back() {
        for s in [
            "knn",
            "forward:20261216T000000Z-forward-ab12cd34",
            "onnx:gr1_dream.toml",
        ] {
            let m: WorldModel = s.parse().unwrap();
            assert_eq!(m.to_string(), s);
        }
        assert!("forward:".parse::<WorldModel>().is_err());
        assert!("gr1".parse::<WorldModel>().is_err());
    }
}
