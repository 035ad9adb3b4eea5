//! The encoder registry: `encoders/<id>.json` in the store, and turning what a user
//! types (`builtin`, a spec file, a registered name or id) into an encoder.
//!
//! Each kind of encoder is one [`EncoderKind`] in [`KINDS`]; the registry never looks
//! at kind names itself. A new kind is a new impl and one line in that table.

use crate::builtin::BuiltinKind;
use crate::encoder::{EncoderInfo, EncoderKind, Loaded};
use crate::error::FeatureError;
use crate::models::{models_dirs, pretrained};
use crate::onnx::OnnxKind;
use crate::runtime::Device;
use crate::spec::EncoderSpec;
use raid_schemas::layout::{encoder_path, ENCODERS_DIR};
use raid_store::Store;

/// Every kind of encoder, in the order an `--encoder` argument is offered to them.
pub static KINDS: &[&dyn EncoderKind] = &[&BuiltinKind, &OnnxKind];

/// The kind that takes `arg` directly, if any.
fn kind_accepting(arg: &str) -> Option<&'static dyn EncoderKind> {
    KINDS.iter().copied().find(|k| k.accepts(arg))
}

/// The kind a registry entry was recorded with.
fn kind_of(entry: &Registered) -> Result<&'static dyn EncoderKind, FeatureError> {
    KINDS
        .iter()
        .copied()
        .find(|k| k.name() == entry.info.kind)
        .ok_or_else(|| FeatureError::UnknownKind {
            id: entry.info.id.clone(),
            kind: entry.info.kind.clone(),
            known: KINDS
                .iter()
                .map(|k| k.name())
                .collect::<Vec<_>>()
                .join(", "),
        })
}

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
        let entry: Registered =
            serde_json::from_slice(&bytes).map_err(|source| FeatureError::Registry {
                path: encoder_path(id),
                source,
            })?;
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
        many => Err(FeatureError::AmbiguousName {
            name: key.to_string(),
            camera: camera.to_string(),
            ids: many.iter().map(|e| e.info.id.clone()).collect(),
        }),
    }
}

/// Loads the encoder `arg` names: `builtin`, a spec file (`--name` overrides its
/// name), or the name/id of a registered encoder.
pub async fn load_encoder(
    store: &Store,
    arg: &str,
    name: Option<&str>,
    camera: &str,
    device: Device,
) -> Result<Loaded, FeatureError> {
    if let Some(kind) = kind_accepting(arg) {
        return kind.load(arg, name, camera, device);
    }
    let entry = find(store, arg, camera)
        .await?
        .ok_or_else(|| unknown(arg))?;
    kind_of(&entry)?.reload(&entry.info, entry.source.as_ref(), camera, device)
}

/// The registry entry of encoder `id`, if registered.
pub async fn registered(store: &Store, id: &str) -> Result<Option<Registered>, FeatureError> {
    Ok(list(store).await?.into_iter().find(|e| e.info.id == id))
}

/// Loads a registered encoder again, for the camera it was registered with (one
/// per thread: encoders are not shared).
pub fn reload(entry: &Registered, device: Device) -> Result<Loaded, FeatureError> {
    kind_of(entry)?.reload(
        &entry.info,
        entry.source.as_ref(),
        &entry.info.camera,
        device,
    )
}

/// The encoder id `arg` refers to, without loading a model: `builtin`, a registered
/// name or id, or a spec file (hashing its model).
pub async fn resolve_id(store: &Store, arg: &str, camera: &str) -> Result<String, FeatureError> {
    if let Some(kind) = kind_accepting(arg) {
        return Ok(kind.describe(arg, camera)?.id);
    }
    find(store, arg, camera)
        .await?
        .map(|e| e.info.id)
        .ok_or_else(|| unknown(arg))
}

/// The error of an `--encoder` nothing answers to: for a pretrained encoder's name,
/// that setup has not installed it (and where it was looked for).
fn unknown(arg: &str) -> FeatureError {
    let Some(p) = pretrained(arg) else {
        return FeatureError::UnknownEncoder(arg.to_string());
    };
    let searched: Vec<String> = models_dirs()
        .iter()
        .map(|d| d.join(p.spec).display().to_string())
        .collect();
    FeatureError::NotInstalled {
        name: p.name.to_string(),
        searched: searched.join(", "),
        setup: p.setup,
    }
}

/// The encoder id the `transitions` view carries features of: the one `arg` names,
/// else the only registered encoder for `camera`, else none.
pub async fn session_encoder(
    store: &Store,
    arg: Option<&str>,
    camera: &str,
) -> Result<Option<String>, FeatureError> {
    if let Some(arg) = arg {
        return Ok(Some(resolve_id(store, arg, camera).await?));
    }
    let for_camera: Vec<String> = list(store)
        .await?
        .into_iter()
        .filter(|e| e.info.camera == camera)
        .map(|e| e.info.id)
        .collect();
    Ok(match for_camera.as_slice() {
        [one] => Some(one.clone()),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin::BUILTIN;
    use crate::onnx::ONNX;

    #[test]
    fn every_kind_has_its_own_name() {
        let mut names: Vec<&str> = KINDS.iter().map(|k| k.name()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), KINDS.len(), "{names:?}");
        assert!(names.contains(&BUILTIN) && names.contains(&ONNX));
    }

    #[test]
    fn arguments_go_to_the_kind_that_names_them() {
        assert_eq!(kind_accepting(BUILTIN).map(|k| k.name()), Some(BUILTIN));
        assert_eq!(kind_accepting("enc.toml").map(|k| k.name()), Some(ONNX));
        assert_eq!(kind_accepting("gr1").map(|k| k.name()), None);
    }

    #[test]
    fn a_pretrained_name_nothing_answers_to_says_how_to_install_it() {
        let err = unknown("effnet-lite0").to_string();
        assert!(
            err.contains("`effnet-lite0` is not installed")
                && err.contains("effnet-lite0/effnet_lite0.json")
                && err.contains("make setup"),
            "{err}"
        );
        assert!(matches!(unknown("gr1"), FeatureError::UnknownEncoder(_)));
    }
}
