//! The bounds on one query: its memory and spill space, its wall time
//! ([`QueryLimits`]), the memory all queries of a process share ([`SharedMemory`]),
//! and the session of its own each query runs in ([`one_query`]).

use crate::error::StoreError;
use crate::memory;
use crate::units::ByteSize;
use deltalake::datafusion::execution::disk_manager::DiskManagerBuilder;
use deltalake::datafusion::execution::memory_pool::MemoryPool;
use deltalake::datafusion::execution::runtime_env::{RuntimeEnv, RuntimeEnvBuilder};
use deltalake::datafusion::execution::session_state::SessionStateBuilder;
use deltalake::datafusion::prelude::{DataFrame, SessionContext};
use std::sync::Arc;
use std::time::Duration;

/// Memory a session may use unless told otherwise: enough for the store's queries,
/// little enough that a runaway query leaves a 24 GiB machine alive.
pub const DEFAULT_MEMORY_LIMIT: ByteSize = ByteSize(4 << 30);

/// Time a query may run unless told otherwise.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(300);

/// Bounds on what one query of a session may use. Every session has them (the
/// defaults unless [`Store::session_with_limits`] says otherwise).
///
/// [`Store::session_with_limits`]: crate::Store::session_with_limits
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueryLimits {
    /// Memory of the query's operators plus the result [`query_read_only`] collects;
    /// also the most its operators may spill to temporary files. `None`: unbounded.
    ///
    /// [`query_read_only`]: crate::output::query_read_only
    pub memory: Option<ByteSize>,
    /// Wall time of one [`query_read_only`] call, planning to last batch. `None`:
    /// unbounded. A streaming query (`generate_series`, a recursive CTE) may never
    /// reach the memory limit, so only this stops it.
    ///
    /// [`query_read_only`]: crate::output::query_read_only
    pub timeout: Option<Duration>,
}

impl Default for QueryLimits {
    fn default() -> Self {
        QueryLimits {
            memory: Some(DEFAULT_MEMORY_LIMIT),
            timeout: Some(DEFAULT_TIMEOUT),
        }
    }
}

impl QueryLimits {
    /// No bounds: what a `SessionContext` not made by [`Store::session`] has.
    ///
    /// [`Store::session`]: crate::Store::session
    pub const UNBOUNDED: QueryLimits = QueryLimits {
        memory: None,
        timeout: None,
    };

    /// The limits `ctx` was made with ([`QueryLimits::UNBOUNDED`] for a context not
    /// made by this crate).
    pub fn of(ctx: &SessionContext) -> QueryLimits {
        ctx.state()
            .config()
            .get_extension::<QueryLimits>()
            .map_or(QueryLimits::UNBOUNDED, |l| *l)
    }

    /// The runtime that enforces the memory limit: a pool shared by every operator
    /// and a spill directory bounded by the same size.
    pub(crate) fn runtime(&self) -> Result<Arc<RuntimeEnv>, StoreError> {
        let mut b = RuntimeEnvBuilder::new();
        if let Some(limit) = self.memory {
            b = b
                .with_memory_pool(memory::query_pool(Some(limit.bytes()), None))
                .with_max_temp_directory_size(limit.0);
        }
        Ok(b.build_arc()?)
    }

    /// `base` (its object stores and caches) with a memory pool and a spill
    /// directory of one query's own, the pool also drawing from `shared`.
    fn query_runtime(
        &self,
        base: &RuntimeEnv,
        shared: Option<&SharedMemory>,
    ) -> Result<Arc<RuntimeEnv>, StoreError> {
        let mut runtime = base.clone();
        let limit = self.memory.map(ByteSize::bytes);
        runtime.memory_pool = memory::query_pool(limit, shared.map(|s| s.pool.clone()));
        let mut disk = DiskManagerBuilder::default();
        if let Some(limit) = self.memory {
            disk = disk.with_max_temp_directory_size(limit.0);
        }
        runtime.disk_manager = Arc::new(disk.build()?);
        Ok(Arc::new(runtime))
    }
}

/// Memory that all the queries of a process draw from together, each within its
/// own [`QueryLimits::memory`] too (`serve --total-memory`). A query whose
/// reservation would pass it stops with [`StoreError::TotalMemory`].
#[derive(Debug, Clone)]
pub struct SharedMemory {
    limit: ByteSize,
    pool: Arc<dyn MemoryPool>,
}

impl SharedMemory {
    /// `limit` bytes to share.
    pub fn new(limit: ByteSize) -> SharedMemory {
        SharedMemory {
            limit,
            pool: memory::shared_pool(limit.bytes()),
        }
    }

    /// The bytes shared.
    pub fn limit(&self) -> ByteSize {
        self.limit
    }

    /// The bytes the running queries hold now.
    pub fn reserved(&self) -> usize {
        self.pool.reserved()
    }

    /// The shared memory `ctx` draws from (`None` for a session not made by
    /// [`one_query`] with one).
    pub fn of(ctx: &SessionContext) -> Option<SharedMemory> {
        ctx.state()
            .config()
            .get_extension::<SharedMemory>()
            .map(|s| (*s).clone())
    }
}

/// `df`, planned on a session of the store, bound to a session of its own for one
/// run: the same tables, views and settings, with a memory pool and a spill
/// directory of its own, each bounded by the session's [`QueryLimits`], so that
/// queries running at once do not share one budget. With `shared`, every byte the
/// query reserves is also drawn from it.
pub fn one_query(
    df: DataFrame,
    shared: Option<&SharedMemory>,
) -> Result<(SessionContext, DataFrame), StoreError> {
    let (state, plan) = df.into_parts();
    let limits = state
        .config()
        .get_extension::<QueryLimits>()
        .map_or(QueryLimits::UNBOUNDED, |l| *l);
    let runtime = limits.query_runtime(state.runtime_env(), shared)?;
    // The catalogs are the session's own: a default one made anew would replace
    // the one that holds the tables, in the catalog list both sessions share.
    let mut config = state
        .config()
        .clone()
        .with_create_default_catalog_and_schema(false);
    if let Some(shared) = shared {
        config = config.with_extension(Arc::new(shared.clone()));
    }
    let state = SessionStateBuilder::new_from_existing(state)
        .with_config(config)
        .with_runtime_env(runtime)
        .build();
    Ok((
        SessionContext::new_with_state(state.clone()),
        DataFrame::new(state, plan),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::location::Store;
    use crate::session::SessionOptions;

    #[tokio::test]
    async fn every_session_is_bounded_by_default() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().display().to_string()).unwrap();
        let ctx = store.session(SessionOptions::default()).await.unwrap();
        assert_eq!(QueryLimits::of(&ctx), QueryLimits::default());
        let pool = &ctx.runtime_env().memory_pool;
        assert!(matches!(
            pool.memory_limit(),
            deltalake::datafusion::execution::memory_pool::MemoryLimit::Finite(n)
                if n as u64 == DEFAULT_MEMORY_LIMIT.0
        ));
        assert_eq!(
            QueryLimits::of(&SessionContext::new()),
            QueryLimits::UNBOUNDED
        );
    }
}
