//! What one `raidstore rebuild` changed (`rebuilds/<id>.json`), and the lease
//! records that keep two rebuilds of one store from running at once
//! (`leases/<name>/<seq>.json`).

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The report of one rebuild, written once, when it has finished.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RebuildRecord {
    /// Rebuild id: `<UTC time>-rebuild-<8 hex>`.
    pub id: String,
    /// When it started (RFC 3339, UTC).
    pub started_at: String,
    /// Wall time in seconds.
    pub seconds: f64,
    /// Who ran it (the lease owner).
    pub owner: String,
    /// The pipeline file's sha256.
    pub config_sha256: String,
    /// Source files matched by the config's globs.
    pub files_seen: usize,
    /// Of those, the files not even opened: unchanged since the last rebuild.
    #[serde(default)]
    pub files_unchanged: usize,
    /// Of those, the files read and found to hold bytes already in the store (an
    /// `ingest` before the first rebuild, a copy of a known file, a file touched).
    #[serde(default)]
    pub files_already_ingested: usize,
    /// Source files ingested by this rebuild (new bytes).
    pub files_ingested: Vec<String>,
    /// sha256 of each salvaged source that a file ingested by this rebuild, found
    /// at its URI, superseded (its rows removed in favour of the new file's).
    #[serde(default)]
    pub sources_superseded: Vec<String>,
    /// Source files that failed, with why; nothing of them was written.
    pub files_failed: Vec<(String, String)>,
    /// Episodes committed by this rebuild's ingest (of the new source files).
    pub episodes_added: usize,
    /// Steps of those episodes, over all of them.
    pub steps_added: usize,
    /// Feature vectors added, over every encoder.
    pub features_added: u64,
    /// Episodes whose normalisation statistics were computed.
    pub stats_added: usize,
    /// Each bank of the config: its id before and after, and the tags moved.
    pub banks: Vec<BankChange>,
    /// Delta version of each table that the banks were built or checked against
    /// (`None`: the table did not exist), as a bank manifest's lineage records it.
    pub table_versions: BTreeMap<String, Option<u64>>,
    /// Every source file whose bytes are in the store after this rebuild, as it was
    /// on disk: the next rebuild does not read a file that is still exactly so.
    #[serde(default)]
    pub files_known: Vec<KnownFile>,
    /// Wall seconds of each stage, in the order they ran (`sources`, `features`,
    /// `stats`, `bank <name>`), so a slow night shows where its time went.
    #[serde(default)]
    pub stage_seconds: Vec<(String, f64)>,
}

/// A source file as a rebuild found it (a local file, or an object in a bucket). Any write to the file changes its status
/// change time, which no tool can set back (unlike the modification time that
/// `touch -r`, `cp -p` or `rsync -t` restore), so a file rewritten in place is
/// never taken for the one the store has.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct KnownFile {
    /// Absolute path.
    pub path: String,
    /// Size in bytes.
    pub bytes: u64,
    /// Modification time, nanoseconds since the Unix epoch.
    pub mtime_ns: i128,
    /// Status change time, nanoseconds since the Unix epoch (0 where the platform
    /// has none).
    #[serde(default)]
    pub ctime_ns: i128,
    /// Inode number (0 where the platform has none): a file replaced by another
    /// (a rename over it) is another file.
    #[serde(default)]
    pub inode: u64,
    /// The entity tag of an object in an object store (`path` is then its URL and
    /// `mtime_ns` its last-modified time): an object written anew has a new one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub etag: Option<String>,
}

impl RebuildRecord {
    /// Whether the rebuild wrote anything at all (rows, snapshots or tags).
    pub fn changed_anything(&self) -> bool {
        !self.files_ingested.is_empty()
            || self.features_added > 0
            || self.stats_added > 0
            || self
                .banks
                .iter()
                .any(|b| b.published || !b.tags_moved.is_empty())
    }
}

/// One bank of a rebuild.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BankChange {
    /// Bank name.
    pub name: String,
    /// The id its `nightly` tag named before (`None`: no such tag yet).
    pub old_id: Option<String>,
    /// The id built from today's inputs.
    pub new_id: String,
    /// Whether this rebuild published a new snapshot.
    pub published: bool,
    /// Whether the build was skipped because no input table had a new version
    /// since the snapshot's lineage.
    pub skipped_unchanged: bool,
    /// Tags this rebuild moved to `new_id`.
    pub tags_moved: Vec<String>,
}

/// One record of a lease's history: the newest record says who holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeaseRecord {
    /// Position in the history (1-based, gapless).
    pub seq: u64,
    /// Who holds (or released) the lease: `host:pid:nonce`.
    pub owner: String,
    /// When it was taken or renewed (RFC 3339, UTC).
    pub at: String,
    /// Until when it holds, unless renewed (RFC 3339, UTC).
    pub expires_at: String,
    /// Whether this record releases the lease.
    pub released: bool,
}
