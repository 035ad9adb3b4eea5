//! Where things live inside a store root.

/// Name of the episodes table.
pub const EPISODES: &str = "episodes";
/// Table of source files, one row per file with its file-level attributes.
pub const SOURCES: &str = "sources";
/// Name of the steps table.
pub const STEPS: &str = "steps";
/// Name of the features table.
pub const FEATURES: &str = "features";
/// Name of the per-episode normalisation statistics table.
pub const EPISODE_STATS: &str = "episode_stats";
/// Name of the bank catalog table (built from manifests, not a Delta table).
pub const BANKS: &str = "banks";
/// Name of the transitions view.
pub const TRANSITIONS: &str = "transitions";

/// Every Delta table of the store, in dependency order.
pub const TABLES: &[&str] = &[EPISODES, SOURCES, STEPS, FEATURES, EPISODE_STATS];

/// Path of a Delta table relative to the store root.
pub fn table_path(name: &str) -> String {
    format!("tables/{name}")
}

/// Folder of encoder descriptions (`encoders/<encoder_id>.json`).
pub const ENCODERS_DIR: &str = "encoders";

/// Path of an encoder description relative to the store root.
pub fn encoder_path(encoder_id: &str) -> String {
    format!("{ENCODERS_DIR}/{encoder_id}.json")
}

/// Folder of bank snapshots (`banks/<name>/<bank_id>/`) and tag histories
/// (`banks/<name>/tags/<tag>/`).
pub const BANKS_DIR: &str = "banks";
/// File name of a bank's manifest (the snapshot's commit point).
pub const BANK_MANIFEST: &str = "manifest.json";
/// Folder of a bank's payload segments (`banks/<name>/segments/<sha256>.arrow`),
/// shared by its snapshots. Snapshot folders are hex ids, so the name never clashes.
pub const BANK_SEGMENTS: &str = "segments";
/// Folder of run outputs (`runs/<run_id>/manifest.json`).
pub const RUNS_DIR: &str = "runs";

/// Table name of the runs catalog in SQL.
pub const RUNS: &str = "runs";
/// Table name of the evaluations catalog in SQL (one row per episode).
pub const EVALS: &str = "evals";
/// File name of a run's manifest (written last).
pub const RUN_MANIFEST: &str = "manifest.json";
/// Folder of sweep outputs (`sweeps/<sweep_id>/`).
pub const SWEEPS_DIR: &str = "sweeps";

/// Folder of rebuild reports (`rebuilds/<id>.json`).
pub const REBUILDS_DIR: &str = "rebuilds";
/// Table name of the rebuilds catalog in SQL (one row per rebuild).
pub const REBUILDS: &str = "rebuilds";
/// Folder of lease histories (`leases/<name>/<seq>.json`).
pub const LEASES_DIR: &str = "leases";

/// Path of one rebuild's report.
pub fn rebuild_path(id: &str) -> String {
    format!("{REBUILDS_DIR}/{id}.json")
}

/// Folder holding the history records of lease `name`.
pub fn lease_dir(name: &str) -> String {
    format!("{LEASES_DIR}/{name}")
}

/// Path of lease-history record `seq`.
pub fn lease_record_path(name: &str, seq: u64) -> String {
    history_record_path(&lease_dir(name), seq)
}

/// Path of record `seq` of an append-only history in folder `dir` (tags, leases):
/// zero-padded, so names sort by sequence and the greatest name is the newest.
pub fn history_record_path(dir: &str, seq: u64) -> String {
    format!("{dir}/{seq:012}.json")
}

/// Folder of one run.
pub fn run_dir(run_id: &str) -> String {
    format!("{RUNS_DIR}/{run_id}")
}

/// Folder of one bank snapshot.
pub fn bank_dir(name: &str, bank_id: &str) -> String {
    format!("{BANKS_DIR}/{name}/{bank_id}")
}

/// Folder of the payload segments of bank `name`.
pub fn segments_dir(name: &str) -> String {
    format!("{BANKS_DIR}/{name}/{BANK_SEGMENTS}")
}

/// Path of the payload segment with content hash `sha256` of bank `name`.
pub fn segment_path(name: &str, sha256: &str) -> String {
    format!("{}/{sha256}.arrow", segments_dir(name))
}

/// Folder holding the history records of one tag of a bank.
pub fn tag_dir(name: &str, tag: &str) -> String {
    format!("{BANKS_DIR}/{name}/tags/{tag}")
}

/// Path of tag-history record `seq` (zero-padded so names sort by sequence).
pub fn tag_record_path(name: &str, tag: &str, seq: u64) -> String {
    history_record_path(&tag_dir(name, tag), seq)
}
