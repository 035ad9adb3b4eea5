//! Bank snapshots: the manifest every consumer pins, its id, tag records, and
//! the rules for names.

use crate::alignment::Alignment;
use crate::error::SchemaError;
pub use crate::ids::{looks_like_id, MIN_ID_PREFIX};
use crate::ids::{BankId, EncoderId, EpisodeId};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;

/// Version of the manifest layout. 2: the payload is a list of segments shared
/// between a bank's snapshots; 1 (still read): one `payload.arrow` per snapshot.
pub const MANIFEST_FORMAT: u32 = 2;

/// How a bank's selection, split, statistics and index are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Protocol {
    /// Seeded selection, statistics from the train split only, only train rows
    /// retrievable, a query never retrieves its own episode.
    #[default]
    Honest,
    /// The RAID reference's selection: first K demos per task, the last 20% of them
    /// validation, statistics from all, validation rows retrievable. Leaks; kept only
    /// to reproduce the reference's numbers.
    Paper,
}

impl Protocol {
    /// The name on the command line and in manifests.
    pub fn as_str(self) -> &'static str {
        match self {
            Protocol::Honest => "honest",
            Protocol::Paper => "paper",
        }
    }

    /// The label every output derived from a bank of this protocol carries.
    pub fn label(self) -> &'static str {
        match self {
            Protocol::Honest => "honest (train-only index, own episode excluded, train-split statistics)",
            Protocol::Paper => {
                "PAPER (RAID reference protocol: validation demos in the index, statistics from all demos; \
                 leaks, not an honest estimate)"
            }
        }
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Protocol {
    type Err = SchemaError;
    fn from_str(s: &str) -> Result<Self, SchemaError> {
        match s {
            "honest" => Ok(Protocol::Honest),
            "paper" => Ok(Protocol::Paper),
            o => Err(SchemaError::UnknownProtocol(o.to_string())),
        }
    }
}

/// What the user asked a bank build for (inputs only, no results).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Selection {
    /// Dataset the episodes come from.
    pub dataset: String,
    /// Encoder whose features make the keys.
    pub encoder_id: EncoderId,
    /// Camera of those features.
    pub camera: String,
    /// Task indices selected (`None`: every task of the dataset).
    pub tasks: Option<Vec<i64>>,
    /// Episodes per task (`None`: see `demos`, else all).
    pub demos_per_task: Option<usize>,
    /// Episodes in all, spread evenly over the tasks (`demos / tasks` per task).
    pub demos: Option<usize>,
    /// Fraction of each task's episodes held out for validation.
    pub val_fraction: f64,
    /// Seed of the honest protocol's shuffle.
    pub seed: u64,
    /// Which recorded action a transition carries (`next` or `same`).
    pub alignment: Alignment,
    /// Selection and leakage protocol.
    pub protocol: Protocol,
}

/// The exact episodes of each split, in selection order.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Splits {
    /// Training episodes (their transitions are the index under `honest`).
    pub train: Vec<EpisodeId>,
    /// Validation episodes.
    pub val: Vec<EpisodeId>,
}

/// Normalisation of one action dimension.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DimNorm {
    /// Values merged.
    pub count: u64,
    /// Mean subtracted.
    pub mean: f64,
    /// Population std of the values.
    pub std: f64,
    /// The std divided by (`max(std, floor)`).
    pub std_used: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// q01, q10, q50, q90, q99 from the merged histogram.
    pub quantiles: Vec<f64>,
}

/// Action normalisation statistics of a bank.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionStats {
    /// Which episodes they come from: `train` (honest) or `all` (paper).
    pub from: String,
    /// Episodes merged.
    pub episodes: usize,
    /// The std floor applied.
    pub std_floor: f64,
    /// One entry per action dimension.
    pub dims: Vec<DimNorm>,
}

/// Row counts of a bank.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Counts {
    /// Training episodes.
    pub train_episodes: usize,
    /// Validation episodes.
    pub val_episodes: usize,
    /// Training transitions.
    pub train_transitions: usize,
    /// Validation transitions.
    pub val_transitions: usize,
    /// Transitions the retrieval index serves.
    pub served: usize,
}

/// One segment of a bank's payload, `banks/<name>/segments/<sha256>.arrow`: the
/// raw transitions (features and actions; no split, key or normalisation) of some
/// episodes, as an uncompressed Arrow IPC file. Snapshots of the bank share it, so
/// a build that adds episodes writes only a segment of the new ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SegmentInfo {
    /// sha256 of the file's bytes (also its name).
    pub sha256: String,
    /// Size in bytes.
    pub bytes: u64,
    /// Transitions of each episode in the file.
    pub episodes: BTreeMap<EpisodeId, usize>,
}

impl SegmentInfo {
    /// Transitions in the file.
    pub fn rows(&self) -> usize {
        self.episodes.values().sum()
    }
}

/// The payload of a bank: its segments (format 2) or one file (format 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PayloadInfo {
    /// Format 1: the file name inside the snapshot folder. Format 2: the folder of
    /// the segments inside the bank's folder.
    pub file: String,
    /// `arrow-ipc-segments` (format 2) or `arrow-ipc-file` (format 1); uncompressed.
    pub format: String,
    /// Format 1: sha256 of the file. Format 2: sha256 of the segments' hashes, one
    /// per line in order (each segment's bytes are checked against its own hash).
    pub sha256: String,
    /// Size in bytes (format 2: of all its segments).
    pub bytes: u64,
    /// Rows (transitions) of the loaded payload.
    pub rows: usize,
    /// Width of `feat_t` / `feat_next`.
    pub feat_dim: usize,
    /// Width of `key` (2 x feat_dim).
    pub key_dim: usize,
    /// The segments, in order (format 2; absent in format 1, so old manifests
    /// serialise, and hash, as they were written).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub segments: Vec<SegmentInfo>,
}

/// Where a bank came from; recorded, but not part of its id (the same content
/// built again later is the same bank).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lineage {
    /// When the snapshot was first published (RFC 3339, UTC).
    pub created_at: String,
    /// raidstore version that built it.
    pub raidstore_version: String,
    /// Delta version of each table read (`None`: the table did not exist).
    pub tables: BTreeMap<String, Option<u64>>,
}

/// `banks/<name>/<id>/manifest.json`: everything needed to pin and reproduce a bank.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BankManifest {
    /// Layout version ([`MANIFEST_FORMAT`]).
    pub format: u32,
    /// The bank id: see [`BankManifest::content_id`].
    pub id: BankId,
    /// Bank name.
    pub name: String,
    /// Protocol (also inside `selection`; repeated so no reader can miss it).
    pub protocol: Protocol,
    /// Label of the protocol for humans.
    pub protocol_label: String,
    /// Encoder of the keys.
    pub encoder_id: EncoderId,
    /// Action alignment.
    pub alignment: Alignment,
    /// The inputs of the build.
    pub selection: Selection,
    /// Episodes of each split.
    pub splits: Splits,
    /// Action normalisation (train split under `honest`).
    pub action_stats: ActionStats,
    /// Episodes and transitions of each split, and those served.
    pub counts: Counts,
    /// Where the rows are: the segments, their digest, sizes and widths.
    pub payload: PayloadInfo,
    /// Provenance (not hashed).
    pub lineage: Lineage,
}

impl BankManifest {
    /// The id this manifest's content hashes to: sha256 over the canonical JSON of
    /// every field except `id`, `name` and `lineage` — which includes the payload's
    /// sha256, so the id covers the payload bytes too.
    pub fn content_id(&self) -> BankId {
        let mut v = serde_json::to_value(self).expect("manifest serialises");
        let obj = v.as_object_mut().expect("manifest is an object");
        for k in ["id", "name", "lineage"] {
            obj.remove(k);
        }
        // serde_json's map is ordered by key: the text is canonical.
        BankId::derive(serde_json::to_string(&v).expect("json").as_bytes())
    }
}

/// One move of a tag: `banks/<name>/tags/<tag>/<seq>.json`, written put-if-absent.
/// The record with the highest `seq` is where the tag points now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TagRecord {
    /// Position in the tag's history, from 1.
    pub seq: u64,
    /// Bank id the tag points to from this move on.
    pub bank_id: BankId,
    /// When the move was made (RFC 3339, UTC).
    pub at: String,
    /// What made the move (`bank build`, `bank tag`).
    pub by: String,
}

/// Checks a bank or tag name: 1-64 of `A-Z a-z 0-9 _ - .`, not starting with `.`
/// or `-`, and not the reserved `tags`.
pub fn check_name(kind: &str, name: &str) -> Result<(), SchemaError> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.');
    if name.is_empty()
        || name.len() > 64
        || !name.chars().all(ok_char)
        || name.starts_with(['.', '-'])
    {
        return Err(SchemaError::BadName {
            kind: kind.to_string(),
            name: name.to_string(),
        });
    }
    if name == "tags" {
        return Err(SchemaError::ReservedName {
            kind: kind.to_string(),
        });
    }
    Ok(())
}

/// Checks a tag name: a valid name that cannot be mistaken for an id prefix.
pub fn check_tag_name(tag: &str) -> Result<(), SchemaError> {
    check_name("tag", tag)?;
    if looks_like_id(tag) {
        return Err(SchemaError::TagLooksLikeId {
            tag: tag.to_string(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_that_read_as_ids_are_refused() {
        for bad in ["cc6b", "CAFE", &"ab".repeat(32), "0123456789"] {
            assert!(check_tag_name(bad).is_err(), "{bad}");
        }
        for good in ["latest", "prod", "abc", "cc6b-nightly", "v1.2", "deadbeefx"] {
            assert!(check_tag_name(good).is_ok(), "{good}");
        }
    }

    #[test]
    fn errors_keep_their_messages() {
        assert_eq!(
            "x".parse::<Protocol>().unwrap_err().to_string(),
            "unknown protocol `x` (expected honest or paper)"
        );
        assert_eq!(
            check_name("bank", "a b").unwrap_err().to_string(),
            "bank name `a b`: use 1-64 letters, digits, `_`, `-` or `.` (not first)"
        );
        assert_eq!(
            check_tag_name("tags").unwrap_err().to_string(),
            "tag name `tags` is reserved"
        );
        assert_eq!(
            check_tag_name("cafe").unwrap_err().to_string(),
            "tag name `cafe` looks like a snapshot id or id prefix (hex, 4+ characters) and would shadow it; choose another"
        );
    }

    #[test]
    fn names_are_checked() {
        assert!(check_name("bank", "spatial_k10-v1.2").is_ok());
        for bad in ["", ".x", "-x", "a/b", "a b", "tags", &"x".repeat(65)] {
            assert!(check_name("bank", bad).is_err(), "{bad}");
        }
    }
}

#[cfg(test)]
mod id_tests {
    use super::*;

    fn manifest() -> BankManifest {
        let norm = DimNorm {
            count: 3,
            mean: 0.1 + 0.2,
            std: 1.0 / 3.0,
            std_used: 1.0 / 3.0,
            min: -1e-300,
            max: 7.0e22,
            quantiles: vec![0.30000000000000004, 2.0 / 3.0],
        };
        BankManifest {
            format: MANIFEST_FORMAT,
            id: BankId::from_stored(""),
            name: "b".into(),
            protocol: Protocol::Honest,
            protocol_label: Protocol::Honest.label().into(),
            encoder_id: EncoderId::from_stored("enc-1"),
            alignment: Alignment::Next,
            selection: Selection {
                dataset: "d".into(),
                encoder_id: EncoderId::from_stored("enc-1"),
                camera: "agentview".into(),
                tasks: Some(vec![0, 1]),
                demos_per_task: Some(2),
                demos: None,
                val_fraction: 0.2,
                seed: u64::MAX,
                alignment: Alignment::Next,
                protocol: Protocol::Honest,
            },
            splits: Splits {
                train: vec![EpisodeId::from_stored("e1")],
                val: vec![EpisodeId::from_stored("e2")],
            },
            action_stats: ActionStats {
                from: "train".into(),
                episodes: 1,
                std_floor: 1e-3,
                dims: vec![norm; 7],
            },
            counts: Counts::default(),
            payload: PayloadInfo {
                file: "payload.arrow".into(),
                format: "arrow-ipc-file".into(),
                sha256: "00".into(),
                bytes: 1,
                rows: 1,
                feat_dim: 2,
                key_dim: 4,
                segments: vec![],
            },
            lineage: Lineage {
                created_at: "now".into(),
                raidstore_version: "0".into(),
                tables: BTreeMap::new(),
            },
        }
    }

    #[test]
    fn the_id_survives_a_json_round_trip_and_ignores_name_and_lineage() {
        let mut m = manifest();
        m.id = m.content_id();
        let back: BankManifest =
            serde_json::from_slice(&serde_json::to_vec_pretty(&m).unwrap()).unwrap();
        assert_eq!(back.content_id(), m.id);
        let mut renamed = back.clone();
        renamed.name = "other".into();
        renamed.lineage.created_at = "later".into();
        assert_eq!(renamed.content_id(), m.id);
        let mut changed = back;
        changed.splits.val.push(EpisodeId::from_stored("e3"));
        assert_ne!(changed.content_id(), m.id);
    }
}
