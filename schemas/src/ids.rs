//! Content-derived identifiers.

use sha2::{Digest, Sha256};
use std::fmt;

/// Stable id of one demonstration: derived from the source file's sha256 and the demo
/// key, so re-ingesting the same bytes yields the same id (and no duplicate).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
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

/// Id of an encoder: a hash of everything that changes its output (model bytes,
/// preprocessing, orientation, camera). A changed encoder is a new id, never an
/// overwrite of old features.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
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
}
