//! Content-derived identifiers.

use sha2::{Digest, Sha256};
use std::fmt;

/// Stable id of one demonstration: derived from the source file's sha256 and the demo
/// key, so re-ingesting the same bytes yields the same id (and no duplicate).
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(transparent)]
pub struct EpisodeId(String);

impl EpisodeId {
    /// Derives the id of `demo_key` inside the source with content hash `source_sha256`.
    pub fn derive(source_sha256: &str, demo_key: &str) -> Self {
        let mut h = Sha256::new();
        h.update(source_sha256.as_bytes());
        h.update(b"\0");
        h.update(demo_key.as_bytes());
        // 128 bits are plenty to avoid collisions and keep ids readable.
        EpisodeId(hex::encode(&h.finalize()[..16]))
    }

    /// Wraps an id read back from the store.
    pub fn from_stored(id: &str) -> Self {
        EpisodeId(id.to_string())
    }

    /// The id as a hex string.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for EpisodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl AsRef<str> for EpisodeId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// Id of an encoder: a hash of everything that changes its output (model bytes,
/// preprocessing, orientation, camera). A changed encoder is a new id, never an
/// overwrite of old features.
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(transparent)]
pub struct EncoderId(String);

impl EncoderId {
    /// Derives the id from a canonical description of the encoder (its bytes).
    pub fn derive(canonical: &[u8]) -> Self {
        // 64 bits: ids stay short in SQL and file names; a store holds a handful.
        EncoderId(format!("enc-{}", &sha256_hex(canonical)[..16]))
    }

    /// Wraps an id read back from the store.
    pub fn from_stored(id: &str) -> Self {
        EncoderId(id.to_string())
    }

    /// The id as text, e.g. `enc-1a2b3c4d5e6f7a8b`.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for EncoderId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl AsRef<str> for EncoderId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// Shortest selector taken as a snapshot-id prefix.
pub const MIN_ID_PREFIX: usize = 4;

/// Whether `selector` reads as a snapshot id or id prefix: hex, at least
/// [`MIN_ID_PREFIX`] long. Such a selector always means an id, never a tag.
pub fn looks_like_id(selector: &str) -> bool {
    selector.len() >= MIN_ID_PREFIX && selector.chars().all(|c| c.is_ascii_hexdigit())
}

/// Id of a bank snapshot: the 64-hex sha256 of its manifest's canonical content
/// (see [`crate::BankManifest::content_id`]).
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(transparent)]
pub struct BankId(String);

impl BankId {
    /// Derives the id from the canonical content it covers (its sha256, hex).
    pub fn derive(canonical: &[u8]) -> Self {
        BankId(sha256_hex(canonical))
    }

    /// Wraps an id read back from the store (a folder name, a manifest, a tag record).
    pub fn from_stored(id: &str) -> Self {
        BankId(id.to_string())
    }

    /// The id as 64 hex characters.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for BankId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl AsRef<str> for BankId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// Id of a run: its folder name under `runs/`, e.g. `20261216T063415Z-raid-4cb56988`.
#[derive(
    Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(transparent)]
pub struct RunId(String);

impl RunId {
    /// Wraps a run folder name, one just made for a new run.
    pub fn new(id: String) -> Self {
        RunId(id)
    }

    /// Wraps an id read back from the store (a folder name or a manifest).
    pub fn from_stored(id: &str) -> Self {
        RunId(id.to_string())
    }

    /// The id as text, the run's folder name.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RunId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl AsRef<str> for RunId {
    fn as_ref(&self) -> &str {
        &self.0
    }
}

/// Characters of an id shown where a person reads it (messages, listings).
pub const SHORT_ID: usize = 12;

/// The first [`SHORT_ID`] characters of `id` (all of it when shorter, and never
/// splitting a character), for display only: ids are recorded and compared in full.
pub fn short_id(id: &str) -> &str {
    match id.char_indices().nth(SHORT_ID) {
        Some((end, _)) => &id[..end],
        None => id,
    }
}

/// Hex sha256 of a byte slice.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_ids_never_panic() {
        assert_eq!(short_id(&"a".repeat(64)), "a".repeat(12));
        assert_eq!(short_id("abc"), "abc");
        assert_eq!(short_id(""), "");
        assert_eq!(short_id("ééééééééééééé"), "éééééééééééé");
    }

    #[test]
    fn episode_id_is_stable_and_depends_on_both_parts() {
        let a = EpisodeId::derive("abc", "demo_0");
        assert_eq!(a, EpisodeId::derive("abc", "demo_0"));
        assert_ne!(a, EpisodeId::derive("abc", "demo_1"));
        assert_ne!(a, EpisodeId::derive("abd", "demo_0"));
        assert_eq!(a.as_str().len(), 32);
    }

    #[test]
    fn ids_serialise_as_bare_strings() {
        let e = EpisodeId::from_stored("0ff4");
        assert_eq!(serde_json::to_string(&e).unwrap(), "\"0ff4\"");
        let b: BankId = serde_json::from_str("\"ff29\"").unwrap();
        assert_eq!(b.as_str(), "ff29");
        assert_eq!(BankId::derive(b"x").as_str(), sha256_hex(b"x"));
        let r = RunId::new("20261216T063415Z-raid-4cb56988".into());
        assert_eq!(
            serde_json::to_string(&r).unwrap(),
            "\"20261216T063415Z-raid-4cb56988\""
        );
        let c: EncoderId = serde_json::from_str("\"enc-1\"").unwrap();
        assert_eq!(c, EncoderId::from_stored("enc-1"));
    }
}
