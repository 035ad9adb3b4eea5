//! `raidstore rebuild`: the pipeline file's flow, run incrementally under the
//! rebuild lease. Each stage is already idempotent on its own (ingest skips bytes
//! it has by sha256, features encodes only steps without a feature, statistics
//! fill only episodes without them, a bank's id is its content), so a rebuild
//! with nothing new writes no Delta commit, no snapshot and moves no tag. A bank
//! whose input tables have not moved since its `nightly` snapshot was built is not
//! even rebuilt: its manifest records the table versions it read.

use crate::config::{BankSpec, LoadedConfig, NIGHTLY};
use crate::error::{FieldError, ServiceError};
use crate::lease::{default_owner, Lease};
use crate::sources::{ingest_planned, plan_source};
use chrono::{DateTime, SecondsFormat, Utc};
use raid_bank::{build_bank, move_tag};
use raid_features::registry::{load_encoder, resolve_id};
use raid_features::{featurise, Device, FeatureOptions};
use raid_schemas::bank::Selection;
use raid_schemas::ids::EncoderId;
use raid_schemas::layout::rebuild_path;
use raid_schemas::{BankChange, KnownFile, RebuildRecord};
use raid_store::Store;
use std::collections::{BTreeMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Name of the lease every rebuild of a store takes.
pub const REBUILD_LEASE: &str = "rebuild";

/// How a rebuild runs.
#[derive(Debug, Clone, Default)]
pub struct RebuildOptions {
    /// Lease owner (default: `host:pid:nonce`).
    pub owner: Option<String>,
    /// The night the rebuild is for (default: now): its dated tag, id and
    /// `started_at`. The lease always runs on the wall clock, so a backfill of a
    /// past or future night still keeps every other rebuild out while it runs, and
    /// only while it runs.
    pub now: Option<DateTime<Utc>>,
    /// Draw progress bars.
    pub progress: bool,
    /// Set to stop the rebuild ([`ServiceError::Cancelled`]) within 100 ms, while it
    /// waits for the lease or in the middle of a stage: the stages are abandoned as
    /// a crash would abandon them, which leaves every commit whole (each stage is
    /// crash-safe), and the lease is released.
    pub cancel: Option<Arc<AtomicBool>>,
}

impl RebuildOptions {
    fn now(&self) -> DateTime<Utc> {
        self.now.unwrap_or_else(Utc::now)
    }

    /// Whether the caller asked the rebuild to stop.
    fn cancelled(&self) -> bool {
        self.cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::SeqCst))
    }
}

/// Resolves once the caller asks the rebuild to stop (never, without a switch).
async fn until_cancelled(opts: &RebuildOptions) {
    while !opts.cancelled() {
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}

/// Renews the lease every third of its ttl for as long as it is polled, so a stage
/// longer than the ttl never lets a second rebuild take over; returns only when a
/// renewal fails (the lease was lost or the store is unreachable).
async fn keep_alive(lease: &mut Lease, ttl: std::time::Duration) -> ServiceError {
    let every = (ttl / 3).max(std::time::Duration::from_secs(1));
    loop {
        tokio::time::sleep(every).await;
        if let Err(e) = lease.renew(Utc::now()).await {
            return e.into();
        }
    }
}

/// Runs one rebuild of `store` from `config`; returns (and stores as
/// `rebuilds/<id>.json`) what it changed.
pub async fn rebuild(
    store: &Store,
    config: &LoadedConfig,
    opts: &RebuildOptions,
) -> Result<RebuildRecord, ServiceError> {
    let started = Instant::now();
    let start = opts.now();
    let owner = opts.owner.clone().unwrap_or_else(default_owner);
    let c = &config.config;
    let ttl = c.lease.ttl()?;
    let ttl_std = ttl
        .to_std()
        .map_err(|e| FieldError::new("lease.ttl_seconds", e))?;
    let wait = std::time::Duration::from_secs(c.lease.wait_seconds);
    let mut lease = tokio::select! {
        lease = Lease::acquire_waiting(store, REBUILD_LEASE, &owner, ttl, wait, Utc::now) => lease?,
        () = until_cancelled(opts) => return Err(ServiceError::Cancelled),
    };
    let stages = tokio::select! {
        r = run_stages(store, config, opts, start) => r,
        e = keep_alive(&mut lease, ttl_std) => Err(e),
        () = until_cancelled(opts) => Err(ServiceError::Cancelled),
    };
    let result = match stages {
        Ok(mut record) => {
            record.id = rebuild_id(start);
            record.owner = owner;
            record.seconds = started.elapsed().as_secs_f64();
            let bytes = serde_json::to_vec_pretty(&record).expect("a rebuild record serialises");
            store
                .put_if_absent(&rebuild_path(&record.id), bytes)
                .await
                .map(|_| record)
                .map_err(ServiceError::from)
        }
        Err(e) => Err(e),
    };
    match result {
        Ok(record) => {
            lease.release(Utc::now()).await?;
            Ok(record)
        }
        Err(e) => {
            // The stages commit whole units only; let the next rebuild in now.
            let _ = lease.release(Utc::now()).await;
            Err(e)
        }
    }
}

/// `<UTC time>-rebuild-<8 hex>`: sorts by time, unique across racing processes.
fn rebuild_id(start: DateTime<Utc>) -> String {
    format!(
        "{}-rebuild-{:08x}",
        start.format("%Y%m%dT%H%M%SZ"),
        rand::random::<u32>()
    )
}

/// The stages in order (the caller keeps the lease alive meanwhile).
async fn run_stages(
    store: &Store,
    config: &LoadedConfig,
    opts: &RebuildOptions,
    start: DateTime<Utc>,
) -> Result<RebuildRecord, ServiceError> {
    let c = &config.config;
    let mut record = RebuildRecord {
        id: String::new(),
        started_at: start.to_rfc3339_opts(SecondsFormat::Millis, true),
        seconds: 0.0,
        owner: String::new(),
        config_sha256: config.sha256.clone(),
        files_seen: 0,
        files_unchanged: 0,
        files_already_ingested: 0,
        files_ingested: Vec::new(),
        sources_superseded: Vec::new(),
        files_failed: Vec::new(),
        episodes_added: 0,
        steps_added: 0,
        features_added: 0,
        stats_added: 0,
        banks: Vec::new(),
        table_versions: BTreeMap::new(),
        files_known: Vec::new(),
        stage_seconds: Vec::new(),
    };
    let mut clock = StageClock::default();
    let previous = store.newest_rebuild_record().await?;
    let known: HashSet<KnownFile> = previous
        .as_ref()
        .map(|p| p.files_known.iter().cloned().collect())
        .unwrap_or_default();
    // Every source is listed before any is read, so one that names nothing stops
    // the rebuild before it has ingested anything.
    let mut planned = Vec::with_capacity(c.sources.len());
    for (i, source) in c.sources.iter().enumerate() {
        planned.push(plan_source(i, source, &known, &mut record).await?);
    }
    for p in planned {
        ingest_planned(store, p, opts.progress, &mut record).await?;
    }
    clock.lap(&mut record, "sources");
    for e in &c.encoders {
        let (encoder, spec) =
            load_encoder(store, &e.encoder, e.name.as_deref(), &e.camera, Device::Cpu).await?;
        let fopts = FeatureOptions {
            progress: opts.progress,
            ..Default::default()
        };
        record.features_added += featurise(store, encoder, spec.as_ref(), &fopts)
            .await?
            .encoded;
    }
    clock.lap(&mut record, "features");
    record.stats_added = raid_stats::fill_missing(store).await?;
    clock.lap(&mut record, "stats");
    let versions = table_versions(store).await?;
    let checked = Checked {
        versions: &versions,
        previous: previous.as_ref(),
        config_sha256: &config.sha256,
    };
    for b in &c.banks {
        let encoder_id = resolve_id(store, &b.encoder, &b.camera)
            .await
            .map_err(|error| ServiceError::BankEncoder {
                name: b.name.clone(),
                error: Box::new(error),
            })?;
        let sel = b.selection(EncoderId::from_stored(&encoder_id));
        let change = rebuild_bank(store, b, sel, &c.tags, &checked, start)
            .await
            .map_err(|error| ServiceError::Bank {
                name: b.name.clone(),
                error,
            })?;
        record.banks.push(change);
        clock.lap(&mut record, &format!("bank {}", b.name));
    }
    record.table_versions = versions;
    Ok(record)
}

/// Times the stages of one rebuild, each from the end of the one before.
struct StageClock(Instant);

impl Default for StageClock {
    fn default() -> Self {
        Self(Instant::now())
    }
}

impl StageClock {
    /// Records the time since the last lap as stage `name`'s.
    fn lap(&mut self, record: &mut RebuildRecord, name: &str) {
        let now = Instant::now();
        let seconds = now.duration_since(self.0).as_secs_f64();
        record.stage_seconds.push((name.to_string(), seconds));
        self.0 = now;
    }
}

/// Delta version of every table.
async fn table_versions(store: &Store) -> Result<BTreeMap<String, Option<u64>>, ServiceError> {
    Ok(store
        .table_info()
        .await?
        .into_iter()
        .map(|t| (t.name, t.version))
        .collect())
}

/// What a bank's inputs are checked against: the tables' versions now, and the
/// newest earlier rebuild.
struct Checked<'a> {
    versions: &'a BTreeMap<String, Option<u64>>,
    previous: Option<&'a RebuildRecord>,
    config_sha256: &'a str,
}

impl Checked<'_> {
    /// Whether snapshot `id` of `bank` was built, or confirmed, from exactly the
    /// inputs there are now: its manifest read these table versions with this
    /// selection, or the last rebuild, from this same pipeline file, ended at these
    /// versions with `id` as the bank's snapshot (a build whose content already
    /// existed keeps the first build's lineage).
    async fn unchanged(
        &self,
        store: &Store,
        bank: &str,
        id: &str,
        sel: &raid_schemas::bank::Selection,
    ) -> Result<bool, raid_bank::BankError> {
        let by_lineage = store
            .bank_manifest(bank, id)
            .await?
            .is_some_and(|m| &m.selection == sel && &m.lineage.tables == self.versions);
        let by_previous = self.previous.is_some_and(|r| {
            r.config_sha256 == self.config_sha256
                && r.table_versions == *self.versions
                && r.banks.iter().any(|b| b.name == bank && b.new_id == id)
        });
        Ok(by_lineage || by_previous)
    }
}

/// Builds one bank (of selection `sel`) unless its inputs provably did not move,
/// then moves its tags.
async fn rebuild_bank(
    store: &Store,
    spec: &BankSpec,
    sel: Selection,
    tags: &crate::config::TagSpec,
    checked: &Checked<'_>,
    start: DateTime<Utc>,
) -> Result<BankChange, raid_bank::BankError> {
    let nightly = store.tag_head(&spec.name, NIGHTLY).await?;
    let old_id = nightly.map(|h| h.bank_id.to_string());
    let unchanged = match &old_id {
        Some(id) => checked.unchanged(store, &spec.name, id, &sel).await?,
        None => false,
    };
    let (new_id, published) = if unchanged {
        (old_id.clone().expect("unchanged implies a snapshot"), false)
    } else {
        let report = build_bank(store, &spec.name, sel).await?;
        (report.manifest.id.to_string(), report.created)
    };
    let mut tags_moved = Vec::new();
    let dated = tags.dated_tag(start);
    for (on, tag) in [(tags.nightly, NIGHTLY), (tags.dated, dated.as_str())] {
        if on && move_tag(store, &spec.name, tag, &new_id, "rebuild").await? {
            tags_moved.push(tag.to_string());
        }
    }
    Ok(BankChange {
        name: spec.name.clone(),
        old_id,
        new_id,
        published,
        skipped_unchanged: unchanged,
        tags_moved,
    })
}

/// A human summary of a rebuild: what was added and each bank's old → new id.
pub fn summary(r: &RebuildRecord) -> String {
    let mut out = format!(
        "rebuild {} ({:.2} s): {} of {} source files ingested ({} failed, {} unchanged and not \
         read, {} already in the store), {} episodes, {} steps, {} features, statistics of {} \
         episodes",
        r.id,
        r.seconds,
        r.files_ingested.len(),
        r.files_seen,
        r.files_failed.len(),
        r.files_unchanged,
        r.files_already_ingested,
        r.episodes_added,
        r.steps_added,
        r.features_added,
        r.stats_added
    );
    if !r.sources_superseded.is_empty() {
        let short: Vec<&str> = r
            .sources_superseded
            .iter()
            .map(|s| raid_schemas::short_id(s))
            .collect();
        out.push_str(&format!(
            "\n  superseded earlier versions (salvaged, or replaced: the new file at their URI): {}",
            short.join(", ")
        ));
    }
    for (file, why) in &r.files_failed {
        out.push_str(&format!("\n  failed: {file}: {why}"));
    }
    for b in &r.banks {
        let short = |id: &str| raid_schemas::short_id(id).to_string();
        let what = if b.skipped_unchanged {
            "inputs unchanged, not rebuilt"
        } else if b.published {
            "new snapshot"
        } else {
            "same content, nothing published"
        };
        out.push_str(&format!(
            "\n  bank {}: {} -> {} ({what}); tags moved: {}",
            b.name,
            b.old_id.as_deref().map_or("-".to_string(), short),
            short(&b.new_id),
            if b.tags_moved.is_empty() {
                "none".to_string()
            } else {
                b.tags_moved.join(", ")
            }
        ));
    }
    if !r.stage_seconds.is_empty() {
        let stages: Vec<String> = r
            .stage_seconds
            .iter()
            .map(|(stage, s)| format!("{stage} {s:.2} s"))
            .collect();
        out.push_str(&format!("\n  stages: {}", stages.join(", ")));
    }
    if !r.changed_anything() {
        out.push_str("\n  nothing changed");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::Duration;

    #[tokio::test]
    async fn a_stage_longer_than_the_ttl_keeps_the_lease() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().to_str().unwrap()).unwrap();
        let ttl = Duration::seconds(1);
        let mut lease = Lease::acquire(&store, REBUILD_LEASE, "long", ttl, Utc::now())
            .await
            .unwrap();
        let stage = tokio::time::sleep(std::time::Duration::from_millis(2500));
        tokio::select! {
            () = stage => {}
            e = keep_alive(&mut lease, std::time::Duration::from_secs(1)) => panic!("{e}"),
        }
        let second = Lease::acquire(&store, REBUILD_LEASE, "other", ttl, Utc::now()).await;
        assert!(
            matches!(second, Err(crate::LeaseError::Held { ref owner, .. }) if owner == "long"),
            "2.5 s into a 1 s lease, it is still held: {second:?}"
        );
        lease.release(Utc::now()).await.unwrap();
    }

    /// The pipeline file `text`, loaded from `dir`.
    fn config(dir: &std::path::Path, text: &str) -> LoadedConfig {
        let path = dir.join("pipeline.toml");
        std::fs::write(&path, text).unwrap();
        crate::PipelineConfig::load(&path).unwrap()
    }

    /// Options of a rebuild for the night `as_of`.
    fn as_of(as_of: DateTime<Utc>) -> RebuildOptions {
        RebuildOptions {
            now: Some(as_of),
            ..Default::default()
        }
    }

    #[tokio::test]
    async fn as_of_names_the_night_and_the_lease_keeps_the_wall_clock() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        let config = config(dir.path(), "[lease]\nttl_seconds = 600\n");
        let ttl = Duration::minutes(10);
        let held = Lease::acquire(&store, REBUILD_LEASE, "holder", ttl, Utc::now())
            .await
            .unwrap();
        for night in [
            Utc::now() - Duration::days(30),
            Utc::now() + Duration::days(30),
        ] {
            let refused = rebuild(&store, &config, &as_of(night)).await;
            assert!(
                matches!(&refused, Err(ServiceError::Lease(crate::LeaseError::Held { owner, .. })) if owner == "holder"),
                "a rebuild as of {night} runs beside the holder: {refused:?}"
            );
        }
        held.release(Utc::now()).await.unwrap();
        let night = DateTime::parse_from_rfc3339("2026-01-01T03:00:00Z")
            .unwrap()
            .with_timezone(&Utc);
        let record = rebuild(&store, &config, &as_of(night)).await.unwrap();
        assert!(record.id.starts_with("20260101T030000Z"), "{}", record.id);
        let head = crate::lease::head(&store, REBUILD_LEASE)
            .await
            .unwrap()
            .unwrap();
        let at = DateTime::parse_from_rfc3339(&head.at).unwrap();
        let off = (Utc::now() - at.with_timezone(&Utc)).num_seconds().abs();
        assert!(
            off < 60,
            "the lease was written {off} s off the wall clock: {head:?}"
        );
    }

    #[tokio::test]
    async fn the_summary_counts_files_already_in_the_store() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        let data = dir.path().join("incoming");
        raid_ingest::synth::write_dataset(&raid_ingest::synth::SynthOptions {
            out: data.clone(),
            tasks: 2,
            demos: 1,
            min_steps: 4,
            max_steps: 5,
            image_size: 8,
            seed: 1,
            ..Default::default()
        })
        .unwrap();
        let reader = Arc::new(raid_ingest::LiberoReader);
        let opts = raid_ingest::IngestOptions::default();
        raid_ingest::ingest_paths(&store, reader, std::slice::from_ref(&data), &opts)
            .await
            .unwrap();
        let text = "[[source]]\nformat = \"libero\"\npaths = [\"incoming\"]\n";
        let record = rebuild(
            &store,
            &config(dir.path(), text),
            &RebuildOptions::default(),
        )
        .await
        .unwrap();
        let line = summary(&record);
        assert_eq!(record.files_seen, 2);
        assert!(
            line.contains("0 of 2 source files ingested (0 failed, 0 unchanged and not read, 2 already in the store)"),
            "{line}"
        );
    }

    #[tokio::test]
    async fn a_source_that_names_nothing_stops_the_rebuild_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path().join("store").to_str().unwrap()).unwrap();
        std::fs::create_dir(dir.path().join("empty")).unwrap();
        let ok = "[[source]]\nformat = \"libero\"\npaths = [\"empty\"]\n";
        let record = rebuild(&store, &config(dir.path(), ok), &RebuildOptions::default())
            .await
            .unwrap();
        assert_eq!(record.files_seen, 0, "an empty folder is fine");
        for missing in ["missing", "empty/*.hdf5"] {
            let text = format!("{ok}[[source]]\nformat = \"libero\"\npaths = [\"{missing}\"]\n");
            let err = rebuild(
                &store,
                &config(dir.path(), &text),
                &RebuildOptions::default(),
            )
            .await
            .unwrap_err()
            .to_string();
            assert!(err.contains(missing), "{err}");
        }
    }
}
