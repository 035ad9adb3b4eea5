//! Reading the bank catalog: snapshots (`banks/<name>/<id>/manifest.json`) and
//! tag histories (`banks/<name>/tags/<tag>/<seq>.json`, newest record wins).
//! Writing them is the bank stage's business; this is what every reader shares.

use crate::error::StoreError;
use crate::location::Store;
use raid_schemas::bank::TagRecord;
use raid_schemas::eval::EVAL_KIND;
use raid_schemas::layout::{
    bank_dir, rebuild_path, run_dir, tag_dir, BANKS_DIR, BANK_MANIFEST, REBUILDS_DIR, RUNS_DIR,
    RUN_MANIFEST,
};
use raid_schemas::{BankManifest, EvalManifest, RebuildRecord, RunManifest};

/// One published snapshot and the tags that point at it now.
#[derive(Debug, Clone)]
pub struct CatalogEntry {
    /// The snapshot's manifest.
    pub manifest: BankManifest,
    /// Tags whose newest record names this snapshot.
    pub tags: Vec<String>,
}

impl Store {
    /// Names of the banks in the store.
    pub async fn bank_names(&self) -> Result<Vec<String>, StoreError> {
        self.list_dirs(BANKS_DIR).await
    }

    /// Ids of the published snapshots of bank `name` (those with a manifest), sorted.
    pub async fn bank_ids(&self, name: &str) -> Result<Vec<String>, StoreError> {
        let mut ids = Vec::new();
        for d in self.list_dirs(&format!("{BANKS_DIR}/{name}")).await? {
            if d == "tags" {
                continue;
            }
            let files = self.list_objects(&bank_dir(name, &d)).await?;
            if files.iter().any(|f| f == BANK_MANIFEST) {
                ids.push(d);
            }
        }
        Ok(ids)
    }

    /// The manifest of snapshot `id` of bank `name`, if published.
    pub async fn bank_manifest(
        &self,
        name: &str,
        id: &str,
    ) -> Result<Option<BankManifest>, StoreError> {
        let path = format!("{}/{BANK_MANIFEST}", bank_dir(name, id));
        match self.get_object(&path).await? {
            None => Ok(None),
            Some(bytes) => serde_json::from_slice(&bytes)
                .map(Some)
                .map_err(|error| StoreError::StoredJson { path, error }),
        }
    }

    /// Names of the tags bank `name` has (its folders under `banks/<name>/tags`), sorted.
    pub async fn bank_tags(&self, name: &str) -> Result<Vec<String>, StoreError> {
        self.list_dirs(&format!("{BANKS_DIR}/{name}/tags")).await
    }

    /// Every record of tag `tag` of bank `name`, oldest first.
    pub async fn tag_history(&self, name: &str, tag: &str) -> Result<Vec<TagRecord>, StoreError> {
        let dir = tag_dir(name, tag);
        let mut out = Vec::new();
        for f in self.list_objects(&dir).await? {
            let path = format!("{dir}/{f}");
            let bytes = self
                .get_object(&path)
                .await?
                .ok_or_else(|| StoreError::Vanished { path: path.clone() })?;
            let rec: TagRecord = serde_json::from_slice(&bytes)
                .map_err(|error| StoreError::StoredJson { path, error })?;
            out.push(rec);
        }
        out.sort_by_key(|r| r.seq);
        Ok(out)
    }

    /// Where tag `tag` of bank `name` points now (its newest record).
    pub async fn tag_head(&self, name: &str, tag: &str) -> Result<Option<TagRecord>, StoreError> {
        Ok(self.tag_history(name, tag).await?.pop())
    }

    /// Every published snapshot of every bank, with its current tags, ordered by
    /// name then creation time.
    pub async fn bank_catalog(&self) -> Result<Vec<CatalogEntry>, StoreError> {
        let mut out = Vec::new();
        for name in self.bank_names().await? {
            let mut heads = Vec::new();
            for tag in self.bank_tags(&name).await? {
                if let Some(h) = self.tag_head(&name, &tag).await? {
                    heads.push((tag, h.bank_id));
                }
            }
            let mut entries = Vec::new();
            for id in self.bank_ids(&name).await? {
                // A folder whose manifest names another id (renamed or copied by
                // hand) is not that snapshot: list snapshots by manifest id only.
                if let Some(manifest) = self
                    .bank_manifest(&name, &id)
                    .await?
                    .filter(|m| m.id.as_str() == id)
                {
                    let tags = heads
                        .iter()
                        .filter(|(_, b)| b.as_str() == id)
                        .map(|(t, _)| t.clone())
                        .collect();
                    entries.push(CatalogEntry { manifest, tags });
                }
            }
            entries.sort_by(|a, b| {
                a.manifest
                    .lineage
                    .created_at
                    .cmp(&b.manifest.lineage.created_at)
            });
            out.extend(entries);
        }
        Ok(out)
    }

    /// The manifest of training run `id`, if it finished (evaluations are not runs
    /// of this kind: see [`Store::eval_manifest`]).
    pub async fn run_manifest(&self, id: &str) -> Result<Option<RunManifest>, StoreError> {
        self.manifest_of_kind(id, false).await
    }

    /// The manifest of evaluation `id`, if it finished.
    pub async fn eval_manifest(&self, id: &str) -> Result<Option<EvalManifest>, StoreError> {
        self.manifest_of_kind(id, true).await
    }

    /// `runs/<id>/manifest.json` parsed as `T` when it is an eval manifest exactly
    /// when `eval` says so.
    async fn manifest_of_kind<T: serde::de::DeserializeOwned>(
        &self,
        id: &str,
        eval: bool,
    ) -> Result<Option<T>, StoreError> {
        let path = format!("{}/{RUN_MANIFEST}", run_dir(id));
        let Some(bytes) = self.get_object(&path).await? else {
            return Ok(None);
        };
        let value: serde_json::Value =
            serde_json::from_slice(&bytes).map_err(|error| StoreError::StoredJson {
                path: path.clone(),
                error,
            })?;
        if (value.get("kind").and_then(|k| k.as_str()) == Some(EVAL_KIND)) != eval {
            return Ok(None);
        }
        serde_json::from_value(value)
            .map(Some)
            .map_err(|error| StoreError::StoredJson { path, error })
    }

    /// Every finished training run (folders under `runs/` with a manifest), oldest first.
    pub async fn run_manifests(&self) -> Result<Vec<RunManifest>, StoreError> {
        let mut out = Vec::new();
        for id in self.list_dirs(RUNS_DIR).await? {
            if let Some(m) = self.run_manifest(&id).await? {
                out.push(m);
            }
        }
        out.sort_by(|a, b| a.created_at.cmp(&b.created_at).then(a.id.cmp(&b.id)));
        Ok(out)
    }

    /// Every finished evaluation, oldest first.
    pub async fn eval_manifests(&self) -> Result<Vec<EvalManifest>, StoreError> {
        let mut out = Vec::new();
        for id in self.list_dirs(RUNS_DIR).await? {
            if let Some(m) = self.eval_manifest(&id).await? {
                out.push(m);
            }
        }
        out.sort_by(|a, b| a.created_at.cmp(&b.created_at).then(a.id.cmp(&b.id)));
        Ok(out)
    }

    /// Every finished rebuild's report (`rebuilds/<id>.json`), oldest first.
    pub async fn rebuild_records(&self) -> Result<Vec<RebuildRecord>, StoreError> {
        let mut out = Vec::new();
        for id in self.rebuild_ids().await? {
            out.extend(self.rebuild_record(&id).await?);
        }
        out.sort_by(|a, b| a.started_at.cmp(&b.started_at).then(a.id.cmp(&b.id)));
        Ok(out)
    }

    /// The newest rebuild's report: ids start with the rebuild's start time, so it
    /// is the greatest id, and no other report is read.
    pub async fn newest_rebuild_record(&self) -> Result<Option<RebuildRecord>, StoreError> {
        match self.rebuild_ids().await?.into_iter().max() {
            Some(id) => self.rebuild_record(&id).await,
            None => Ok(None),
        }
    }

    /// Ids of the stored rebuild reports.
    async fn rebuild_ids(&self) -> Result<Vec<String>, StoreError> {
        Ok(self
            .list_objects(REBUILDS_DIR)
            .await?
            .into_iter()
            .filter_map(|n| n.strip_suffix(".json").map(str::to_string))
            .collect())
    }

    /// Rebuild `id`'s report, if stored.
    async fn rebuild_record(&self, id: &str) -> Result<Option<RebuildRecord>, StoreError> {
        let path = rebuild_path(id);
        match self.get_object(&path).await? {
            None => Ok(None),
            Some(bytes) => serde_json::from_slice(&bytes)
                .map(Some)
                .map_err(|error| StoreError::StoredJson { path, error }),
        }
    }
}
