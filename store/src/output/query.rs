//! Read-only SQL within a session's [`QueryLimits`]: statements that would write
//! are refused, the collected result counts against the memory limit, and the
//! whole call against the timeout.

use crate::error::StoreError;
use crate::limits::{QueryLimits, SharedMemory};
use crate::memory::SHARED_EXHAUSTED;
use deltalake::arrow::array::ArrayData;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::datafusion::error::DataFusionError;
use deltalake::datafusion::execution::context::SQLOptions;
use deltalake::datafusion::execution::memory_pool::{MemoryConsumer, MemoryReservation};
use deltalake::datafusion::prelude::{DataFrame, SessionContext};
use futures::StreamExt;
use std::collections::HashSet;

/// Runs `query` refusing anything that writes (DDL, DML such as INSERT or COPY, and
/// session statements), and collects the result, within the session's
/// [`QueryLimits`]: the collected batches count against its memory pool, and the
/// whole call against its timeout. A result with no rows is one empty batch that
/// carries the schema.
pub async fn query_read_only(
    ctx: &SessionContext,
    query: &str,
) -> Result<Vec<RecordBatch>, StoreError> {
    let held = within_limits(ctx, async {
        let df = plan_read_only(ctx, query).await?;
        collect_bounded(ctx, df).await
    })
    .await?;
    Ok(held.batches)
}

/// Runs a plan from [`plan_read_only`] and collects its result, within the session's
/// [`QueryLimits`] as [`query_read_only`] does. For callers that need the plan's
/// schema before the rows (a Flight SQL endpoint announces it first).
pub async fn collect_read_only(
    ctx: &SessionContext,
    df: DataFrame,
) -> Result<Vec<RecordBatch>, StoreError> {
    Ok(collect_read_only_held(ctx, df).await?.batches)
}

/// A collected result, still counted in the memory pool of the session that
/// collected it (and in its [`SharedMemory`]) until it is dropped.
#[derive(Debug)]
pub struct HeldResult {
    /// The batches; a result with no rows is one empty batch that carries the schema.
    pub batches: Vec<RecordBatch>,
    /// The result's memory in the pool, freed when this is dropped.
    pub reservation: MemoryReservation,
}

/// [`collect_read_only`], the result kept counted against the session's memory
/// until the caller drops it: a server that streams the result on holds it that
/// long.
pub async fn collect_read_only_held(
    ctx: &SessionContext,
    df: DataFrame,
) -> Result<HeldResult, StoreError> {
    within_limits(ctx, collect_bounded(ctx, df)).await
}

/// Runs `run` under the session's timeout, and names a refused memory reservation
/// as the memory limit it hit.
async fn within_limits<T>(
    ctx: &SessionContext,
    run: impl std::future::Future<Output = Result<T, StoreError>>,
) -> Result<T, StoreError> {
    let limits = QueryLimits::of(ctx);
    let result = match limits.timeout {
        Some(t) => tokio::time::timeout(t, run)
            .await
            .map_err(|_| StoreError::Timeout(t))?,
        None => run.await,
    };
    let shared = SharedMemory::of(ctx);
    result.map_err(|e| match e {
        StoreError::Sql(df) => match memory_error(&df, limits, shared.as_ref()) {
            Some(e) => {
                tracing::debug!(detail = %df, "query stopped at a memory limit");
                e
            }
            None => StoreError::Sql(df),
        },
        other => other,
    })
}

/// The limit `e` is the refusal of, if it is one: the memory all queries share,
/// or the query's own (its memory, or its spill files).
fn memory_error(
    e: &DataFusionError,
    limits: QueryLimits,
    shared: Option<&SharedMemory>,
) -> Option<StoreError> {
    if let Some(shared) = shared {
        if e.to_string().contains(SHARED_EXHAUSTED) {
            return Some(StoreError::TotalMemory {
                limit: shared.limit(),
            });
        }
    }
    let limit = limits.memory?;
    let spilled = limit_reached(e)?;
    Some(StoreError::MemoryLimit { limit, spilled })
}

/// Whether `e` is the memory pool refusing a reservation (`Some(false)`) or the spill
/// directory reaching its bound (`Some(true)`; DataFusion passes that one up as text
/// inside an Arrow I/O error, so only its wording tells).
fn limit_reached(e: &DataFusionError) -> Option<bool> {
    if e.to_string().contains("max_temp_directory_size") {
        return Some(true);
    }
    matches!(e.find_root(), DataFusionError::ResourcesExhausted(_)).then_some(false)
}

/// The logical plan of `query`, refused ([`StoreError::ReadOnly`]) if the statement
/// would write: DDL, DML and session statements are all off.
pub async fn plan_read_only(ctx: &SessionContext, query: &str) -> Result<DataFrame, StoreError> {
    let opts = SQLOptions::new()
        .with_allow_ddl(false)
        .with_allow_dml(false)
        .with_allow_statements(false);
    ctx.sql_with_options(query, opts)
        .await
        .map_err(|e| match e {
            DataFusionError::Plan(msg)
                if [
                    "DDL not supported",
                    "DML not supported",
                    "Statement not supported",
                ]
                .iter()
                .any(|p| msg.starts_with(p)) =>
            {
                StoreError::ReadOnly(msg)
            }
            other => StoreError::from(other),
        })
}

/// Runs `df`, reserving the memory of each batch it yields in the session's pool, so
/// that a huge result stops at the limit instead of exhausting the machine.
async fn collect_bounded(ctx: &SessionContext, df: DataFrame) -> Result<HeldResult, StoreError> {
    let reservation = MemoryConsumer::new("query result").register(&ctx.runtime_env().memory_pool);
    let mut stream = df.execute_stream().await?;
    let mut seen = HashSet::new();
    let mut batches = Vec::new();
    while let Some(batch) = stream.next().await {
        let batch = batch?;
        reservation.try_grow(new_bytes(&batch, &mut seen))?;
        batches.push(batch);
    }
    if batches.is_empty() {
        batches.push(RecordBatch::new_empty(stream.schema()));
    }
    Ok(HeldResult {
        batches,
        reservation,
    })
}

/// Bytes of the buffers `batch` holds that no earlier batch of the result (recorded
/// in `seen`) holds already. Counting buffers, not rows, is what memory is: the
/// batches of a cross join share their frames, a slice holds its whole buffer, and
/// a view array's values live in data buffers that its rows only point into.
fn new_bytes(batch: &RecordBatch, seen: &mut HashSet<(usize, usize)>) -> usize {
    fn walk(data: &ArrayData, seen: &mut HashSet<(usize, usize)>) -> usize {
        let nulls = data.nulls().map(|n| n.buffer());
        let own: usize = data
            .buffers()
            .iter()
            .chain(nulls)
            .filter(|b| seen.insert((b.as_ptr() as usize, b.len())))
            .map(|b| b.len())
            .sum();
        own + data
            .child_data()
            .iter()
            .map(|c| walk(c, seen))
            .sum::<usize>()
    }
    batch
        .columns()
        .iter()
        .map(|c| walk(&c.to_data(), seen))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::location::Store;

    async fn session(limits: QueryLimits) -> (tempfile::TempDir, SessionContext) {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().display().to_string()).unwrap();
        let (ctx, _) = store
            .session_with_limits(Default::default(), limits)
            .await
            .unwrap();
        (dir, ctx)
    }

    #[tokio::test]
    async fn an_endless_query_stops_at_the_timeout() {
        let (_dir, ctx) = session(QueryLimits {
            memory: None,
            timeout: Some(std::time::Duration::from_millis(500)),
        })
        .await;
        for q in [
            "SELECT count(*) FROM generate_series(1, 100000000000)",
            "WITH RECURSIVE r(n) AS (SELECT 1 UNION ALL SELECT n + 1 FROM r) SELECT count(*) FROM r",
        ] {
            let e = query_read_only(&ctx, q).await.unwrap_err();
            assert!(matches!(e, StoreError::Timeout(_)), "{q}: {e}");
            assert_eq!(e.to_string(), "query timed out after 0.5 s");
        }
    }

    #[tokio::test]
    async fn a_query_over_the_memory_limit_is_refused() {
        let limit = crate::units::ByteSize(16 << 20);
        let (_dir, ctx) = session(QueryLimits {
            memory: Some(limit),
            timeout: Some(std::time::Duration::from_secs(120)),
        })
        .await;
        // An operator's state (a hash aggregate's groups), a collected result, and one
        // whose values live in the data buffers of a view array.
        for q in [
            "SELECT DISTINCT repeat('x', 100) || CAST(value AS VARCHAR) FROM generate_series(1, 2000000)",
            "SELECT repeat('x', 100) AS s FROM generate_series(1, 1000000)",
            "SELECT arrow_cast(repeat('x', 100000) || CAST(value AS VARCHAR), 'Utf8View') \
             FROM generate_series(1, 1000)",
        ] {
            let e = query_read_only(&ctx, q).await.unwrap_err();
            assert!(matches!(e, StoreError::MemoryLimit { .. }), "{q}: {e}");
            assert!(
                e.to_string().starts_with("query exceeded the memory limit of 16 MiB"),
                "{e}"
            );
        }
        // Within the limit the same session still answers.
        let b = query_read_only(&ctx, "SELECT count(*) FROM generate_series(1, 1000)")
            .await
            .unwrap();
        assert_eq!(b[0].num_rows(), 1);
    }

    #[tokio::test]
    async fn an_empty_result_keeps_its_schema() {
        let (_dir, ctx) = session(QueryLimits::default()).await;
        let b = query_read_only(&ctx, "SELECT 1 AS one WHERE false")
            .await
            .unwrap();
        assert_eq!(b.len(), 1);
        assert_eq!(b[0].schema().field(0).name(), "one");
    }
}
