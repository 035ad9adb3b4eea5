//! The memory pools that bound queries: one of its own for each query, and,
//! optionally, one that all the queries of a process draw from together.

use deltalake::datafusion::common::human_readable_size;
use deltalake::datafusion::error::{DataFusionError, Result};
use deltalake::datafusion::execution::memory_pool::{
    GreedyMemoryPool, MemoryConsumer, MemoryLimit, MemoryPool, MemoryReservation,
    TrackConsumersPool,
};
use std::fmt;
use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// Words that start the error of a reservation the shared pool refused. DataFusion
/// passes a pool's error up as text, and operators spill only on a
/// `ResourcesExhausted` error, so the kind stays that and the words tell it apart.
pub(crate) const SHARED_EXHAUSTED: &str = "the memory shared by all running queries is in use";

/// Largest consumers a refused reservation's error names.
const TOP_CONSUMERS: NonZeroUsize = NonZeroUsize::new(3).expect("3 is not zero");

/// A pool of `limit` bytes that every query of a process draws from.
pub(crate) fn shared_pool(limit: usize) -> Arc<dyn MemoryPool> {
    Arc::new(TrackConsumersPool::new(
        GreedyMemoryPool::new(limit),
        TOP_CONSUMERS,
    ))
}

/// The pool of one query (or one session): at most `limit` bytes (`None`: no
/// bound of its own), each also drawn from `shared` when given. Its error names the
/// query's largest consumers.
pub(crate) fn query_pool(
    limit: Option<usize>,
    shared: Option<Arc<dyn MemoryPool>>,
) -> Arc<dyn MemoryPool> {
    let pool = QueryPool {
        limit,
        used: AtomicUsize::new(0),
        shared,
    };
    Arc::new(TrackConsumersPool::new(pool, TOP_CONSUMERS))
}

/// See [`query_pool`].
#[derive(Debug)]
struct QueryPool {
    limit: Option<usize>,
    used: AtomicUsize,
    shared: Option<Arc<dyn MemoryPool>>,
}

impl MemoryPool for QueryPool {
    fn name(&self) -> &str {
        "query"
    }

    fn register(&self, consumer: &MemoryConsumer) {
        if let Some(shared) = &self.shared {
            shared.register(consumer);
        }
    }

    fn unregister(&self, consumer: &MemoryConsumer) {
        if let Some(shared) = &self.shared {
            shared.unregister(consumer);
        }
    }

    fn grow(&self, reservation: &MemoryReservation, additional: usize) {
        self.used.fetch_add(additional, Ordering::Relaxed);
        if let Some(shared) = &self.shared {
            shared.grow(reservation, additional);
        }
    }

    fn shrink(&self, reservation: &MemoryReservation, shrink: usize) {
        self.used.fetch_sub(shrink, Ordering::Relaxed);
        if let Some(shared) = &self.shared {
            shared.shrink(reservation, shrink);
        }
    }

    fn try_grow(&self, reservation: &MemoryReservation, additional: usize) -> Result<()> {
        let limit = self.limit.unwrap_or(usize::MAX);
        self.used
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |used| {
                used.checked_add(additional).filter(|n| *n <= limit)
            })
            .map_err(|used| {
                DataFusionError::ResourcesExhausted(format!(
                    "Failed to allocate additional {} for {} with {} already allocated for this reservation - {} remain available for the query",
                    human_readable_size(additional),
                    reservation.consumer().name(),
                    human_readable_size(reservation.size()),
                    human_readable_size(limit.saturating_sub(used)),
                ))
            })?;
        let Some(shared) = &self.shared else {
            return Ok(());
        };
        shared.try_grow(reservation, additional).map_err(|e| {
            self.used.fetch_sub(additional, Ordering::Relaxed);
            match e {
                DataFusionError::ResourcesExhausted(m) => {
                    DataFusionError::ResourcesExhausted(format!("{SHARED_EXHAUSTED}: {m}"))
                }
                other => other,
            }
        })
    }

    fn reserved(&self) -> usize {
        self.used.load(Ordering::Relaxed)
    }

    fn memory_limit(&self) -> MemoryLimit {
        match self.limit {
            Some(n) => MemoryLimit::Finite(n),
            None => MemoryLimit::Infinite,
        }
    }
}

impl fmt::Display for QueryPool {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let used = human_readable_size(self.reserved());
        match self.limit {
            Some(n) => write!(f, "query(used: {used}, limit: {})", human_readable_size(n)),
            None => write!(f, "query(used: {used})"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_query_has_its_own_limit_and_all_share_the_shared_one() {
        let shared = shared_pool(100);
        let (a, b) = (
            query_pool(Some(60), Some(shared.clone())),
            query_pool(Some(60), Some(shared.clone())),
        );
        let ra = MemoryConsumer::new("a").register(&a);
        let rb = MemoryConsumer::new("b").register(&b);
        ra.try_grow(50).unwrap();
        let own = ra.try_grow(20).unwrap_err().to_string();
        assert!(!own.contains(SHARED_EXHAUSTED), "{own}");
        let both = rb.try_grow(60).unwrap_err().to_string();
        assert!(both.contains(SHARED_EXHAUSTED), "{both}");
        assert_eq!((a.reserved(), b.reserved(), shared.reserved()), (50, 0, 50));
        rb.try_grow(50).unwrap();
        drop(ra);
        assert_eq!(
            shared.reserved(),
            50,
            "a query's memory returns when it ends"
        );
        rb.try_grow(10).unwrap();
    }
}
