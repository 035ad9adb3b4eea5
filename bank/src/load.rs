//! Loading a snapshot, verifying it first: the payload must hash to the manifest's
//! `payload.sha256` and the manifest's content must hash to its id.

use crate::error::BankError;
use crate::payload::Payload;
use crate::refs::resolve;
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::bank_dir;
use raid_schemas::{short_id, BankManifest};
use raid_store::Store;

/// A verified snapshot in memory.
#[derive(Debug, Clone)]
pub struct Bank {
    /// Its manifest.
    pub manifest: BankManifest,
    /// Its payload.
    pub payload: Payload,
}

/// Reads and verifies snapshot `id` of bank `name`, returning its manifest and
/// payload bytes.
pub async fn read_verified(
    store: &Store,
    name: &str,
    id: &str,
) -> Result<(BankManifest, Vec<u8>), BankError> {
    let corrupt = |reason: String| BankError::Corrupt {
        name: name.into(),
        id: id.into(),
        reason,
    };
    let manifest = store
        .bank_manifest(name, id)
        .await?
        .ok_or_else(|| corrupt("no manifest.json".into()))?;
    let content = manifest.content_id();
    if manifest.id.as_str() != id {
        return Err(corrupt(format!(
            "the snapshot folder is named {id} but its manifest says {}: the folder was renamed or copied after publishing",
            manifest.id
        )));
    }
    if content.as_str() != id {
        return Err(corrupt(format!(
            "manifest.json does not hash to its id (content hashes to {content}, manifest says {}): it was changed after publishing",
            manifest.id
        )));
    }
    let path = format!("{}/{}", bank_dir(name, id), manifest.payload.file);
    let bytes = store
        .get_object(&path)
        .await?
        .ok_or_else(|| corrupt(format!("{path} is missing")))?;
    if bytes.len() as u64 != manifest.payload.bytes {
        return Err(corrupt(format!(
            "{path} has {} bytes, the manifest says {} (truncated?)",
            bytes.len(),
            manifest.payload.bytes
        )));
    }
    let sha = sha256_hex(&bytes);
    if sha != manifest.payload.sha256 {
        return Err(corrupt(format!(
            "{path} has sha256 {}, the manifest says {}: the payload was changed after publishing",
            short_id(&sha),
            short_id(&manifest.payload.sha256)
        )));
    }
    Ok((manifest, bytes))
}

/// Loads snapshot `id` of bank `name` after verifying it.
pub async fn load(store: &Store, name: &str, id: &str) -> Result<Bank, BankError> {
    let (manifest, bytes) = read_verified(store, name, id).await?;
    let payload = Payload::from_ipc(bytes, manifest.payload.feat_dim)?;
    if payload.len() != manifest.payload.rows {
        return Err(BankError::Corrupt {
            name: name.into(),
            id: id.into(),
            reason: format!(
                "payload has {} rows, the manifest says {}",
                payload.len(),
                manifest.payload.rows
            ),
        });
    }
    Ok(Bank { manifest, payload })
}

/// Resolves `reference` and loads the snapshot.
pub async fn load_ref(store: &Store, reference: &str) -> Result<Bank, BankError> {
    let r = resolve(store, reference).await?;
    load(store, &r.name, &r.id).await
}
