//! Comparing snapshots and collecting garbage.

use crate::error::BankError;
use raid_schemas::layout::{
    bank_dir, segments_dir, BANKS_DIR, BANK_MANIFEST, BANK_SEGMENTS, RUNS_DIR,
};
use raid_schemas::BankManifest;
use raid_store::objects::ObjectInfo;
use raid_store::Store;
use std::collections::{BTreeSet, HashSet};
use std::fmt;

/// What changed from one snapshot to another.
#[derive(Debug, Clone, PartialEq)]
pub struct BankDiff {
    /// Episodes in `b` only.
    pub added: Vec<String>,
    /// Episodes in `a` only.
    pub removed: Vec<String>,
    /// Episodes in both whose split differs.
    pub moved: Vec<String>,
    /// Per action dimension: (mean a, mean b, std a, std b).
    pub stats: Vec<(f64, f64, f64, f64)>,
    /// Fields other than episodes and statistics that differ (encoder, protocol...).
    pub settings: Vec<String>,
}

/// Compares snapshot `a` with snapshot `b`.
pub fn diff(a: &BankManifest, b: &BankManifest) -> BankDiff {
    let eps = |m: &BankManifest| -> BTreeSet<String> {
        m.splits
            .train
            .iter()
            .chain(&m.splits.val)
            .map(|e| e.as_str().to_string())
            .collect()
    };
    let (ea, eb) = (eps(a), eps(b));
    let train_a: HashSet<&str> = a.splits.train.iter().map(|e| e.as_str()).collect();
    let train_b: HashSet<&str> = b.splits.train.iter().map(|e| e.as_str()).collect();
    let mut settings = Vec::new();
    let mut cmp = |what: &str, x: String, y: String| {
        if x != y {
            settings.push(format!("{what}: {x} -> {y}"));
        }
    };
    cmp("protocol", a.protocol.to_string(), b.protocol.to_string());
    cmp(
        "encoder",
        a.encoder_id.to_string(),
        b.encoder_id.to_string(),
    );
    cmp(
        "alignment",
        a.alignment.to_string(),
        b.alignment.to_string(),
    );
    cmp(
        "dataset",
        a.selection.dataset.clone(),
        b.selection.dataset.clone(),
    );
    cmp(
        "seed",
        a.selection.seed.to_string(),
        b.selection.seed.to_string(),
    );
    BankDiff {
        added: eb.difference(&ea).cloned().collect(),
        removed: ea.difference(&eb).cloned().collect(),
        moved: ea
            .intersection(&eb)
            .filter(|e| train_a.contains(e.as_str()) != train_b.contains(e.as_str()))
            .cloned()
            .collect(),
        stats: a
            .action_stats
            .dims
            .iter()
            .zip(&b.action_stats.dims)
            .map(|(x, y)| (x.mean, y.mean, x.std, y.std))
            .collect(),
        settings,
    }
}

impl fmt::Display for BankDiff {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let list = |v: &[String]| {
            v.iter().take(10).cloned().collect::<Vec<_>>().join(", ")
                + if v.len() > 10 { ", ..." } else { "" }
        };
        writeln!(
            f,
            "episodes added: {}{}",
            self.added.len(),
            if self.added.is_empty() {
                String::new()
            } else {
                format!(" ({})", list(&self.added))
            }
        )?;
        writeln!(
            f,
            "episodes removed: {}{}",
            self.removed.len(),
            if self.removed.is_empty() {
                String::new()
            } else {
                format!(" ({})", list(&self.removed))
            }
        )?;
        writeln!(f, "episodes that changed split: {}", self.moved.len())?;
        for s in &self.settings {
            writeln!(f, "{s}")?;
        }
        writeln!(f, "action statistics (mean a -> b, std a -> b):")?;
        for (d, (ma, mb, sa, sb)) in self.stats.iter().enumerate() {
            writeln!(
                f,
                "  dim {d}: mean {ma:.5} -> {mb:.5} ({:+.2e}), std {sa:.5} -> {sb:.5} ({:+.2e})",
                mb - ma,
                sb - sa
            )?;
        }
        Ok(())
    }
}

/// What `bank gc` removed (or would remove).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GcReport {
    /// Snapshots removed: (name, id).
    pub removed: Vec<(String, String)>,
    /// Unpublished leftovers (payload without manifest) removed: folder paths.
    pub orphans: Vec<String>,
    /// Payload segments no remaining snapshot lists, removed: file paths.
    pub segments: Vec<String>,
    /// Snapshots kept.
    pub kept: usize,
    /// Bytes freed.
    pub bytes: u64,
}

/// Ids mentioned anywhere in `runs/*/manifest.json` (any string value).
async fn run_references(store: &Store) -> Result<HashSet<String>, BankError> {
    fn strings(v: &serde_json::Value, out: &mut HashSet<String>) {
        match v {
            serde_json::Value::String(s) => {
                out.insert(s.clone());
            }
            serde_json::Value::Array(a) => a.iter().for_each(|x| strings(x, out)),
            serde_json::Value::Object(o) => o.values().for_each(|x| strings(x, out)),
            _ => {}
        }
    }
    let mut out = HashSet::new();
    for run in store.list_dirs(RUNS_DIR).await? {
        let path = format!("{RUNS_DIR}/{run}/manifest.json");
        if let Some(bytes) = store.get_object(&path).await? {
            let v: serde_json::Value = serde_json::from_slice(&bytes)
                .map_err(|error| BankError::RunManifestJson { path, error })?;
            strings(&v, &mut out);
        }
    }
    Ok(out)
}

/// Removes snapshots that no tag's history and no run manifest references and
/// that were published more than `orphan_age` ago (a younger one may be a build's
/// that has not moved its tag yet), unpublished leftovers older than `orphan_age` (a build in progress has a
/// payload without a manifest for a moment; younger leftovers are left alone), and
/// then the payload segments no remaining snapshot lists, older than `orphan_age`
/// too (a build writes its segment before its manifest). The manifest goes first,
/// so a crash mid-way leaves an unpublished leftover, never a manifest without its
/// payload.
pub async fn gc(
    store: &Store,
    dry_run: bool,
    orphan_age: chrono::Duration,
) -> Result<GcReport, BankError> {
    let runs = run_references(store).await?;
    let mut report = GcReport::default();
    let now = chrono::Utc::now();
    for name in store.bank_names().await? {
        let mut tagged = HashSet::new();
        for tag in store.bank_tags(&name).await? {
            tagged.extend(
                store
                    .tag_history(&name, &tag)
                    .await?
                    .into_iter()
                    .map(|r| r.bank_id.as_str().to_string()),
            );
        }
        let mut listed = HashSet::new();
        for dir in store.list_dirs(&format!("{BANKS_DIR}/{name}")).await? {
            if dir == "tags" || dir == BANK_SEGMENTS {
                continue;
            }
            let path = bank_dir(&name, &dir);
            let files = store.list_tree(&path).await?;
            let manifest = files
                .iter()
                .find(|f| f.path.ends_with(&format!("/{BANK_MANIFEST}")));
            // A build publishes its manifest first and moves its tag after, so a
            // snapshot this young may be one whose tag is about to point at it.
            let young = manifest.is_some_and(|m| m.modified > now - orphan_age);
            let published = manifest.is_some();
            let size: u64 = files.iter().map(|f| f.size).sum();
            let remove = if published {
                let keep = tagged.contains(&dir) || runs.contains(&dir) || young;
                if keep {
                    report.kept += 1;
                    listed.extend(listed_segments(store, &name, &dir).await?);
                } else {
                    report.removed.push((name.clone(), dir.clone()));
                }
                !keep
            } else {
                let newest = files.iter().map(|f| f.modified).max();
                let old = newest.is_none_or(|t| now - t > orphan_age);
                if old {
                    report.orphans.push(path.clone());
                }
                old
            };
            if remove {
                report.bytes += size;
                if !dry_run {
                    let mut files = files;
                    files.sort_by_key(|f| !f.path.ends_with(&format!("/{BANK_MANIFEST}")));
                    for f in files {
                        store.delete_object(&f.path).await?;
                    }
                }
            }
        }
        let unlisted = unlisted_segments(store, &name, &listed, now - orphan_age).await?;
        for f in unlisted {
            report.bytes += f.size;
            if !dry_run {
                store.delete_object(&f.path).await?;
            }
            report.segments.push(f.path);
        }
    }
    Ok(report)
}

/// The segment hashes snapshot `id` of bank `name` lists.
async fn listed_segments(store: &Store, name: &str, id: &str) -> Result<Vec<String>, BankError> {
    Ok(store
        .bank_manifest(name, id)
        .await?
        .map(|m| m.payload.segments.into_iter().map(|s| s.sha256).collect())
        .unwrap_or_default())
}

/// The segment files of bank `name` whose hash is not in `listed`, last written
/// before `before`.
async fn unlisted_segments(
    store: &Store,
    name: &str,
    listed: &HashSet<String>,
    before: chrono::DateTime<chrono::Utc>,
) -> Result<Vec<ObjectInfo>, BankError> {
    let files = store.list_tree(&segments_dir(name)).await?;
    Ok(files
        .into_iter()
        .filter(|f| {
            let file = f.path.rsplit('/').next().unwrap_or_default();
            let sha = file.strip_suffix(".arrow").unwrap_or(file);
            !listed.contains(sha) && f.modified < before
        })
        .collect())
}
