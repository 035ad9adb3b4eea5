//! Publishing snapshots and moving tags, crash-safe on any object store.
//!
//! A snapshot is a new payload segment `banks/<name>/segments/<sha256>.arrow`
//! (when it has episodes no earlier segment holds) then `banks/<name>/<id>/manifest.json`,
//! both written put-if-absent; the manifest is the commit point (readers only see
//! folders that have one, and check every segment against it). Then the tag
//! `latest` moves: a tag is an append-only history of put-if-absent records
//! `tags/<tag>/<seq>.json`; the highest seq wins, and two concurrent moves both
//! land (one gets seq n, the other n + 1), so none is ever lost.

use crate::error::BankError;
use raid_schemas::bank::{check_tag_name, TagRecord};
use raid_schemas::layout::{bank_dir, segment_path, tag_record_path, BANK_MANIFEST};
use raid_schemas::{BankId, BankManifest};
use raid_store::fault::{abort_at, pause_at, BANK_AFTER_MANIFEST, BANK_AFTER_PAYLOAD};
use raid_store::Store;

/// The tag every build moves.
pub const LATEST: &str = "latest";

/// Publishes `manifest` (its id already set) with its new segment (`(path,
/// bytes)`, if any). When a snapshot with that id exists, nothing is written and
/// the stored manifest is returned. Returns the manifest and whether it was new.
pub async fn publish(
    store: &Store,
    manifest: BankManifest,
    segment: Option<(String, Vec<u8>)>,
) -> Result<(BankManifest, bool), BankError> {
    let dir = bank_dir(&manifest.name, manifest.id.as_str());
    if let Some(existing) = store
        .bank_manifest(&manifest.name, manifest.id.as_str())
        .await?
    {
        return Ok((existing, false));
    }
    // A segment is named by its hash: one left by a crashed build, or written by
    // another snapshot, has the same bytes.
    if let Some((path, bytes)) = segment {
        store.put_if_absent(&path, bytes).await?;
    }
    // Crash-test hooks: tests abort here to show a crash never leaves a visible half.
    abort_at(BANK_AFTER_PAYLOAD);
    let text = serde_json::to_vec_pretty(&manifest).expect("manifest serialises");
    let created = store
        .put_if_absent(&format!("{dir}/{BANK_MANIFEST}"), text)
        .await?;
    abort_at(BANK_AFTER_MANIFEST);
    pause_at(BANK_AFTER_MANIFEST);
    if !created {
        // A concurrent build of the same content won the race: use its manifest.
        // Read back, it may be gone already: a gc that raced the two builds.
        let existing = store
            .bank_manifest(&manifest.name, manifest.id.as_str())
            .await?
            .ok_or_else(|| BankError::Vanished {
                name: manifest.name.to_string(),
                id: manifest.id.to_string(),
            })?;
        return Ok((existing, false));
    }
    Ok((manifest, true))
}

/// Checks, after a tag moved onto `manifest`'s snapshot, that the snapshot is still
/// there: a build that found its content already published may have raced a `bank
/// gc` removing that (old, then unreferenced) snapshot. A removed manifest is
/// written again (its content is its id); a removed segment cannot be, and is an
/// error that asks for another build, which rewrites it.
pub async fn ensure_published(store: &Store, manifest: &BankManifest) -> Result<(), BankError> {
    let (name, id) = (manifest.name.as_str(), manifest.id.as_str());
    if store.bank_manifest(name, id).await?.is_none() {
        let text = serde_json::to_vec_pretty(manifest).expect("manifest serialises");
        store
            .put_if_absent(&format!("{}/{BANK_MANIFEST}", bank_dir(name, id)), text)
            .await?;
    }
    for s in &manifest.payload.segments {
        if !store.object_exists(&segment_path(name, &s.sha256)).await? {
            return Err(BankError::Vanished {
                name: name.to_string(),
                id: id.to_string(),
            });
        }
    }
    Ok(())
}

/// Moves of one tag tried before [`move_tag`] gives up on a tag others keep moving.
const TAG_MOVE_ATTEMPTS: usize = 64;

/// Points `tag` of bank `name` at `bank_id` by appending a history record, unless
/// it already points there. Returns whether it moved.
pub async fn move_tag(
    store: &Store,
    name: &str,
    tag: &str,
    bank_id: &str,
    by: &str,
) -> Result<bool, BankError> {
    check_tag_name(tag)?;
    for _ in 0..TAG_MOVE_ATTEMPTS {
        let head = store.tag_head(name, tag).await?;
        if head.as_ref().is_some_and(|h| h.bank_id.as_str() == bank_id) {
            return Ok(false);
        }
        let seq = head.map_or(1, |h| h.seq + 1);
        let rec = TagRecord {
            seq,
            bank_id: BankId::from_stored(bank_id),
            at: chrono::Utc::now().to_rfc3339_opts(chrono::SecondsFormat::Millis, true),
            by: by.to_string(),
        };
        let bytes = serde_json::to_vec_pretty(&rec).expect("tag record serialises");
        if store
            .put_if_absent(&tag_record_path(name, tag, seq), bytes)
            .await?
        {
            return Ok(true);
        }
        // Another move took seq: read the history again and go after it.
    }
    Err(BankError::TagContended {
        name: name.to_string(),
        tag: tag.to_string(),
        attempts: TAG_MOVE_ATTEMPTS,
    })
}
