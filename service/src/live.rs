//! The endpoint's session: kept between queries, and made anew only when a table
//! has a new committed version, so every query reads the latest data without paying
//! for loading four Delta tables each time. Whether a table moved is one existence
//! check of its next commit file per table, made side by side.

use crate::error::ServiceError;
use futures::future::try_join_all;
use raid_schemas::layout::TABLES;
use raid_store::datafusion::prelude::SessionContext;
use raid_store::session::{QueryLimits, DEFAULT_CAMERA};
use raid_store::{SessionOptions, Store, StoreError};
use std::collections::BTreeMap;
use tokio::sync::Mutex;

/// Delta version of each table (`None`: not written yet).
type Versions = BTreeMap<String, Option<u64>>;

/// A session on the latest committed versions, refreshed when they move.
pub struct LiveSession {
    store: Store,
    limits: QueryLimits,
    /// The Ballista scheduler that runs the queries (`None`: in process).
    cluster: Option<String>,
    /// The session and the versions it reads.
    current: Mutex<Option<(Versions, SessionContext)>>,
}

impl LiveSession {
    /// Sessions over `store`, each query bounded by `limits`.
    pub fn new(store: Store, limits: QueryLimits) -> LiveSession {
        LiveSession {
            store,
            limits,
            cluster: None,
            current: Mutex::new(None),
        }
    }

    /// Sessions whose queries the Ballista scheduler at `cluster` runs, when given.
    pub fn on_cluster(self, cluster: Option<String>) -> LiveSession {
        LiveSession { cluster, ..self }
    }

    /// A session that reads the latest committed version of every table, with the
    /// catalog tables and the `transitions` view as `raidstore sql` has them.
    pub async fn get(&self) -> Result<SessionContext, ServiceError> {
        let kept = self.current.lock().await.clone();
        if let Some((read, ctx)) = &kept {
            if !self.moved(read).await? {
                return Ok(ctx.clone());
            }
        }
        let mut current = self.current.lock().await;
        let replaced = current.as_ref().map(|(read, _)| read) != kept.as_ref().map(|(r, _)| r);
        if let (true, Some((_, ctx))) = (replaced, current.as_ref()) {
            // Another query made a new session while this one probed: it is newer.
            return Ok(ctx.clone());
        }
        let encoder = raid_features::registry::session_encoder(&self.store, None, DEFAULT_CAMERA)
            .await
            .map_err(ServiceError::Features)?;
        let opts = SessionOptions {
            encoder,
            camera: Some(DEFAULT_CAMERA.to_string()),
            catalog: true,
            ..Default::default()
        };
        let (ctx, read) = match &self.cluster {
            None => self.store.session_with_limits(opts, self.limits).await?,
            Some(url) => {
                crate::cluster::cluster_session(&self.store, url, opts, self.limits).await?
            }
        };
        tracing::debug!(?read, "new endpoint session");
        // The versions the session read: a commit that landed after them is found
        // by the next probe.
        *current = Some((read, ctx.clone()));
        Ok(ctx)
    }

    /// Whether any table has a commit newer than the version in `read`.
    async fn moved(&self, read: &Versions) -> Result<bool, StoreError> {
        let probes = TABLES.iter().map(|&name| {
            let version = read.get(name).copied().flatten();
            self.store.has_newer_version(name, version)
        });
        Ok(try_join_all(probes).await?.into_iter().any(|newer| newer))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use raid_ingest::synth::{write_dataset, SynthOptions};
    use raid_ingest::{ingest_paths, IngestOptions, LiberoReader};
    use raid_store::output::query_read_only;
    use std::sync::Arc;

    async fn steps(ctx: &SessionContext) -> usize {
        let b = query_read_only(ctx, "SELECT * FROM steps").await.unwrap();
        b.iter().map(|b| b.num_rows()).sum()
    }

    #[tokio::test]
    async fn the_session_is_kept_until_a_table_moves() {
        let dir = tempfile::tempdir().unwrap();
        let files = write_dataset(&SynthOptions {
            out: dir.path().join("demos"),
            tasks: 2,
            demos: 1,
            min_steps: 4,
            max_steps: 4,
            image_size: 8,
            seed: 1,
            ..Default::default()
        })
        .unwrap();
        let store = Store::open(&dir.path().join("store").display().to_string()).unwrap();
        let ingest = |f: &std::path::Path| {
            let (store, f) = (store.clone(), f.to_path_buf());
            async move {
                ingest_paths(
                    &store,
                    Arc::new(LiberoReader),
                    &[f],
                    &IngestOptions::default(),
                )
                .await
                .unwrap()
            }
        };
        let live = LiveSession::new(store.clone(), QueryLimits::default());
        let empty = live.get().await.unwrap();
        assert_eq!(steps(&empty).await, 0, "no table yet: empty, not an error");
        ingest(&files[0]).await;
        let first = live.get().await.unwrap();
        assert_ne!(first.session_id(), empty.session_id(), "tables appeared");
        assert_eq!(steps(&first).await, 4);
        let again = live.get().await.unwrap();
        assert_eq!(
            again.session_id(),
            first.session_id(),
            "nothing moved: kept"
        );
        ingest(&files[1]).await;
        let moved = live.get().await.unwrap();
        assert_ne!(moved.session_id(), first.session_id());
        assert_eq!(steps(&moved).await, 8, "the new commit is visible");
    }
}
