//! Loading a snapshot, verifying it first: the manifest's content must hash to its
//! id, and every payload file (each segment, or a format-1 `payload.arrow`) must
//! have the size and sha256 the manifest gives it.

use crate::error::BankError;
use crate::payload::Payload;
use crate::refs::resolve;
use crate::segment::{segments_digest, Segment};
use raid_schemas::ids::sha256_hex;
use raid_schemas::layout::{bank_dir, segment_path};
use raid_schemas::{short_id, BankManifest};
use raid_store::Store;

/// A verified snapshot in memory.
#[derive(Debug, Clone)]
pub struct Bank {
    /// The snapshot's manifest, verified against its id.
    pub manifest: BankManifest,
    /// Its rows, assembled from its segments and checked against their digests.
    pub payload: Payload,
}

/// The error for snapshot `name@id` failing verification.
fn corrupt(name: &str, id: &str, reason: String) -> BankError {
    BankError::Corrupt {
        name: name.into(),
        id: id.into(),
        reason,
    }
}

/// Reads the manifest of snapshot `id` of bank `name` and checks that it hashes
/// to its id and sits in the folder of that id.
pub async fn verified_manifest(
    store: &Store,
    name: &str,
    id: &str,
) -> Result<BankManifest, BankError> {
    let manifest = store
        .bank_manifest(name, id)
        .await?
        .ok_or_else(|| corrupt(name, id, "no manifest.json".into()))?;
    let content = manifest.content_id();
    if manifest.id.as_str() != id {
        return Err(corrupt(name, id, format!(
            "the snapshot folder is named {id} but its manifest says {}: the folder was renamed or copied after publishing",
            manifest.id
        )));
    }
    if content.as_str() != id {
        return Err(corrupt(name, id, format!(
            "manifest.json does not hash to its id (content hashes to {content}, manifest says {}): it was changed after publishing",
            manifest.id
        )));
    }
    Ok(manifest)
}

/// The bytes of payload file `path` of snapshot `name@id`, checked against the
/// `bytes` and `sha256` its manifest records.
async fn verified_file(
    store: &Store,
    (name, id): (&str, &str),
    path: &str,
    bytes: u64,
    sha256: &str,
) -> Result<Vec<u8>, BankError> {
    let data = store
        .get_object(path)
        .await?
        .ok_or_else(|| corrupt(name, id, format!("{path} is missing")))?;
    verified_bytes((name, id), path, data, bytes, sha256)
}

/// `data`, the bytes read from payload file `path` of snapshot `name@id`, checked
/// against the `bytes` and `sha256` its manifest records.
pub(crate) fn verified_bytes(
    (name, id): (&str, &str),
    path: &str,
    data: Vec<u8>,
    bytes: u64,
    sha256: &str,
) -> Result<Vec<u8>, BankError> {
    if data.len() as u64 != bytes {
        return Err(corrupt(
            name,
            id,
            format!(
                "{path} has {} bytes, the manifest says {bytes} (truncated?)",
                data.len()
            ),
        ));
    }
    let sha = sha256_hex(&data);
    if sha != sha256 {
        return Err(corrupt(
            name,
            id,
            format!(
            "{path} has sha256 {}, the manifest says {}: the payload was changed after publishing",
            short_id(&sha),
            short_id(sha256)
        ),
        ));
    }
    Ok(data)
}

/// The payload of a verified manifest: its segments assembled, or a format-1
/// snapshot's single file.
async fn read_payload(store: &Store, name: &str, m: &BankManifest) -> Result<Payload, BankError> {
    let (id, p) = (m.id.as_str(), &m.payload);
    if p.segments.is_empty() {
        let path = format!("{}/{}", bank_dir(name, id), p.file);
        let bytes = verified_file(store, (name, id), &path, p.bytes, &p.sha256).await?;
        return Payload::from_ipc(bytes, p.feat_dim);
    }
    if segments_digest(&p.segments) != p.sha256 {
        return Err(corrupt(
            name,
            id,
            "payload.sha256 is not the digest of its segments' hashes".into(),
        ));
    }
    let mut segments = Vec::with_capacity(p.segments.len());
    for s in &p.segments {
        let path = segment_path(name, &s.sha256);
        let bytes = verified_file(store, (name, id), &path, s.bytes, &s.sha256).await?;
        segments.push(Segment::from_ipc(bytes, p.feat_dim)?);
    }
    Ok(Payload::assemble(
        &segments,
        &m.splits,
        &m.action_stats.dims,
        m.protocol,
        p.feat_dim,
    ))
}

/// Loads snapshot `id` of bank `name` after verifying it.
pub async fn load(store: &Store, name: &str, id: &str) -> Result<Bank, BankError> {
    let manifest = verified_manifest(store, name, id).await?;
    let payload = read_payload(store, name, &manifest).await?;
    if payload.len() != manifest.payload.rows {
        return Err(corrupt(
            name,
            id,
            format!(
                "payload has {} rows, the manifest says {}",
                payload.len(),
                manifest.payload.rows
            ),
        ));
    }
    Ok(Bank { manifest, payload })
}

/// Resolves `reference` and loads the snapshot.
pub async fn load_ref(store: &Store, reference: &str) -> Result<Bank, BankError> {
    let r = resolve(store, reference).await?;
    load(store, &r.name, &r.id).await
}
