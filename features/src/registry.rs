//! The encoder registry: `encoders/<id>.json` in the store, and turning what a user
//! types (`builtin`, a spec file, a registered name or id) into an encoder.

use crate::builtin::{BuiltinEncoder, BUILTIN};
use crate::encoder::{Encoder, EncoderInfo};
use crate::error::FeatureError;
use crate::onnx::{Device, OnnxEncoder};
use crate::spec::EncoderSpec;
use raid_schemas::layout::{encoder_path, ENCODERS_DIR};
use raid_store::Store;
use std::path::Path;

/// A registry entry: the encoder's info plus, for ONNX encoders, the spec it was
/// loaded from (absolute paths), so a name alone can load it again.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Registered {
    /// Identity of the encoder.
    #[serde(flatten)]
    pub info: EncoderInfo,
    /// The spec file's contents (ONNX encoders).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<EncoderSpec>,
}

/// Records `info` as `encoders/<id>.json` unless already there.
pub async fn register(
    store: &Store,
    info: &EncoderInfo,
    source: Option<&EncoderSpec>,
) -> Result<bool, FeatureError> {
    let entry = Registered {
        info: info.clone(),
        source: source.cloned(),
    };
    let bytes = serde_json::to_vec_pretty(&entry).expect("registry entry serialises");
    Ok(store.put_if_absent(&encoder_path(&info.id), bytes).await?)
}

/// Every registered encoder, sorted by id.
pub async fn list(store: &Store) -> Result<Vec<Registered>, FeatureError> {
    let mut out = Vec::new();
    for file in store.list_objects(ENCODERS_DIR).await? {
        let Some(id) = file.strip_suffix(".json") else {
            continue;
        };
        let bytes = store
            .get_object(&encoder_path(id))
            .await?
            .unwrap_or_default();
        let entry: Registered = serde_json::from_slice(&bytes)
            .map_err(|e| FeatureError::Invalid(format!("{}: {e}", encoder_path(id))))?;
        out.push(entry);
    }
    Ok(out)
}

/// Finds a registered encoder by id, or by name and camera (the newest wins if
/// several share a name: there is none such, names are per camera and recipe).
async fn find(store: &Store, key: &str, camera: &str) -> Result<Option<Registered>, FeatureError> {
    let all = list(store).await?;
    if let Some(e) = all.iter().find(|e| e.info.id == key) {
        return Ok(Some(e.clone()));
    }
    let named: Vec<&Registered> = all
        .iter()
        .filter(|e| e.info.name == key && e.info.camera == camera)
        .collect();
    match named.as_slice() {
        [] => Ok(None),
        [one] => Ok(Some((*one).clone())),
        many => Err(FeatureError::Invalid(format!(
            "encoder name `{key}` is ambiguous for camera {camera}: ids {}; pass an id",
            many.iter()
                .map(|e| e.info.id.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ))),
    }
}

fn looks_like_spec(arg: &str) -> bool {
    let p = Path::new(arg);
    p.is_file() || arg.ends_with(".toml") || arg.ends_with(".json")
}

/// Loads the encoder `arg` names: `builtin`, a spec file (`--name` overrides its
/// name), or the name/id of a registered encoder.
pub async fn load_encoder(
    store: &Store,
    arg: &str,
    name: Option<&str>,
    camera: &str,
    device: Device,
) -> Result<(Box<dyn Encoder>, Option<EncoderSpec>), FeatureError> {
    if arg == BUILTIN {
        return Ok((Box::new(BuiltinEncoder::new(camera)), None));
    }
    let spec = if looks_like_spec(arg) {
        let mut spec = EncoderSpec::load(Path::new(arg))?;
        if let Some(n) = name {
            spec.name = Some(n.to_string());
        }
        spec
    } else {
        let entry = find(store, arg, camera)
            .await?
            .ok_or_else(|| FeatureError::UnknownEncoder(arg.to_string()))?;
        if entry.info.kind == BUILTIN {
            return Ok((Box::new(BuiltinEncoder::new(camera)), None));
        }
        let spec = entry.source.clone().ok_or_else(|| {
            FeatureError::Invalid(format!("{}: registered without a spec", entry.info.id))
        })?;
        let enc = OnnxEncoder::load(spec.clone(), camera, device)?;
        if enc.info().id != entry.info.id {
            return Err(FeatureError::Model {
                path: spec.model.clone(),
                reason: format!(
                    "changed since it was registered as {} ({}): that is a new encoder; \
                     pass the spec file to featurise with it",
                    entry.info.name, entry.info.id
                ),
            });
        }
        return Ok((Box::new(enc), Some(spec)));
    };
    let enc = OnnxEncoder::load(spec.clone(), camera, device)?;
    Ok((Box::new(enc), Some(spec)))
}

/// The encoder id `arg` refers to, without loading a model: `builtin`, a registered
/// name or id, or a spec file (hashing its model).
pub async fn resolve_id(store: &Store, arg: &str, camera: &str) -> Result<String, FeatureError> {
    if arg == BUILTIN {
        return Ok(BuiltinEncoder::new(camera).info().id.clone());
    }
    if looks_like_spec(arg) {
        let spec = EncoderSpec::load(Path::new(arg))?;
        let name = spec.name.clone().unwrap_or_default();
        return Ok(EncoderInfo::new(&name, "onnx", spec.dim, camera, spec.canonical()?).id);
    }
    find(store, arg, camera)
        .await?
        .map(|e| e.info.id)
        .ok_or_else(|| FeatureError::UnknownEncoder(arg.to_string()))
}
