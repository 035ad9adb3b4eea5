//! The Encoder trait: a batch of frames in, one `D`-dim f32 vector per frame out;
//! and [`EncoderKind`], how each kind of encoder is named and loaded.

use crate::error::FeatureError;
use crate::frame::Frame;
use crate::runtime::Device;
use crate::spec::EncoderSpec;
use raid_schemas::EncoderId;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// A preprocessed input batch: a dense f32 tensor in the model's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct InputBatch {
    /// Values, row-major in `shape`.
    pub data: Vec<f32>,
    /// Tensor shape; `shape[0]` is the number of frames.
    pub shape: Vec<usize>,
}

impl InputBatch {
    /// Number of frames in the batch.
    pub fn len(&self) -> usize {
        self.shape.first().copied().unwrap_or(0)
    }

    /// Whether the batch holds no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Turns stored frames into an encoder's input tensor. Runs on its own thread in
/// the featurisation pipeline, overlapping with inference.
pub trait Preprocess: Send + Sync {
    /// Decodes, orients, resizes and normalises `frames` into one batch. Fails when
    /// a frame's size is not what the encoder accepts.
    fn prepare(&self, frames: &[Frame<'_>]) -> Result<InputBatch, FeatureError>;
}

/// What an encoder is, as registered in the store (`encoders/<id>.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EncoderInfo {
    /// Hash of everything that changes the output.
    pub id: String,
    /// Human name (`--name`), e.g. `gr1` or `builtin`.
    pub name: String,
    /// `builtin` or `onnx`.
    pub kind: String,
    /// Output width D.
    pub dim: usize,
    /// Camera the encoder reads, e.g. `agentview`.
    pub camera: String,
    /// The canonical description the id was derived from (model sha256, preprocessing).
    pub spec: serde_json::Value,
}

impl EncoderInfo {
    /// Builds the info of an encoder whose canonical description is `spec`.
    pub fn new(name: &str, kind: &str, dim: usize, camera: &str, spec: serde_json::Value) -> Self {
        let canonical =
            serde_json::json!({ "kind": kind, "dim": dim, "camera": camera, "spec": spec });
        let id = EncoderId::derive(canonical.to_string().as_bytes());
        EncoderInfo {
            id: id.as_str().to_string(),
            name: name.to_string(),
            kind: kind.to_string(),
            dim,
            camera: camera.to_string(),
            spec,
        }
    }
}

/// An image encoder: preprocessing (shareable across threads) plus inference.
pub trait Encoder: Send {
    /// Identity and shape of the encoder.
    fn info(&self) -> &EncoderInfo;
    /// The preprocessing stage, to run on another thread.
    fn preprocessor(&self) -> Arc<dyn Preprocess>;
    /// Runs the model on a prepared batch: `batch.len() * dim` values, row-major.
    fn encode(&mut self, batch: &InputBatch) -> Result<Vec<f32>, FeatureError>;
}

/// A loaded encoder and, for encoders loaded from a spec, that spec (recorded in
/// the registry on the first commit).
pub type Loaded = (Box<dyn Encoder>, Option<EncoderSpec>);

/// One kind of encoder (`builtin`, `onnx`): which `--encoder` arguments name one
/// directly, how it loads, and how a registered one loads again. The registry
/// holds every kind in its `KINDS` table.
pub trait EncoderKind: Sync {
    /// The `kind` recorded in `encoders/<id>.json`.
    fn name(&self) -> &'static str;
    /// Whether `arg` names an encoder of this kind directly (rather than by a
    /// registered name or id).
    fn accepts(&self, arg: &str) -> bool;
    /// The identity of the encoder `arg` names for `camera`, without loading a model.
    fn describe(&self, arg: &str, camera: &str) -> Result<EncoderInfo, FeatureError>;
    /// Loads the encoder `arg` names for `camera`; `name` overrides its registry name.
    fn load(
        &self,
        arg: &str,
        name: Option<&str>,
        camera: &str,
        device: Device,
    ) -> Result<Loaded, FeatureError>;
    /// Loads again, for `camera`, the encoder registered as `info` (with the spec
    /// `source` it was loaded from, for encoders loaded from one).
    fn reload(
        &self,
        info: &EncoderInfo,
        source: Option<&EncoderSpec>,
        camera: &str,
        device: Device,
    ) -> Result<Loaded, FeatureError>;
}

/// Prepares and encodes `frames` in one call (tests and small jobs).
pub fn encode_frames(
    encoder: &mut dyn Encoder,
    frames: &[Frame<'_>],
) -> Result<Vec<f32>, FeatureError> {
    let batch = encoder.preprocessor().prepare(frames)?;
    encoder.encode(&batch)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn id_depends_on_spec_and_camera_but_not_name() {
        let spec = serde_json::json!({"model_sha256": "ab"});
        let a = EncoderInfo::new("x", "onnx", 4, "agentview", spec.clone());
        assert_eq!(
            a.id,
            EncoderInfo::new("y", "onnx", 4, "agentview", spec.clone()).id
        );
        assert_ne!(
            a.id,
            EncoderInfo::new("x", "onnx", 4, "eye_in_hand", spec).id
        );
        let other = serde_json::json!({"model_sha256": "ac"});
        assert_ne!(
            a.id,
            EncoderInfo::new("x", "onnx", 4, "agentview", other).id
        );
        assert!(a.id.starts_with("enc-"));
    }
}
