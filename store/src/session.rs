//! One DataFusion session with every table of the store registered, plus views.

use crate::catalog::CatalogEntry;
use crate::catalog_table::{Catalog, CatalogTable};
use crate::error::StoreError;
use crate::location::Store;
use crate::memory;
use deltalake::arrow::array::{
    ArrayRef, BooleanArray, Float64Array, Float64Builder, Int64Array, ListBuilder, StringArray,
    StringBuilder,
};
use deltalake::arrow::datatypes::SchemaRef;
use deltalake::arrow::record_batch::RecordBatch;
use deltalake::datafusion::catalog::MemTable;
use deltalake::datafusion::datasource::TableProvider;
use deltalake::datafusion::execution::disk_manager::DiskManagerBuilder;
use deltalake::datafusion::execution::memory_pool::MemoryPool;
use deltalake::datafusion::execution::runtime_env::{RuntimeEnv, RuntimeEnvBuilder};
use deltalake::datafusion::execution::session_state::SessionStateBuilder;
use deltalake::datafusion::prelude::{DataFrame, SessionConfig, SessionContext};
use raid_schemas::eval::EvalEpisode;
use raid_schemas::layout::{
    BANKS, EPISODES, EPISODE_STATS, EVALS, FEATURES, REBUILDS, RUNS, SOURCES, STEPS, TRANSITIONS,
};
use raid_schemas::schema::{
    banks_schema, episode_stats_schema, episodes_schema, evals_schema, features_read_schema,
    rebuilds_schema, runs_schema, sources_schema, steps_schema,
};
use raid_schemas::Alignment;
use raid_schemas::{EvalManifest, RebuildRecord, RunManifest};
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

/// Name under which the physical steps table is registered. `steps` itself is a view
/// that keeps only steps whose episode row is committed: steps are committed before
/// their episodes row, so a crash between the two commits never shows a half source.
pub const RAW_STEPS: &str = "raw_steps";

/// Name under which the physical sources table is registered. `sources` itself is
/// a view of the sources that have committed episodes: a source's row is committed
/// before its episodes rows, as its steps are.
pub const RAW_SOURCES: &str = "raw_sources";

/// Camera whose features `transitions` carries unless told otherwise.
pub const DEFAULT_CAMERA: &str = "agentview";

/// Choices that shape the views of a session; each is recorded wherever it is used.
#[derive(Debug, Clone, Default)]
pub struct SessionOptions {
    /// Which recorded action a transition carries.
    pub alignment: Alignment,
    /// Encoder id whose features `transitions` carries as `feat_t`/`feat_next`
    /// (`None`: no feature columns).
    pub encoder: Option<String>,
    /// Camera of those features (`None`: [`DEFAULT_CAMERA`]).
    pub camera: Option<String>,
    /// Rows per record batch (`None`: DataFusion's default). Jobs that stream frames
    /// keep it small so a batch of frames stays a few megabytes.
    pub batch_size: Option<usize>,
    /// Also register the catalog tables `banks`, `runs`, `evals` and `rebuilds`, listed from the store's
    /// manifests when a query scans them (for `raidstore sql`, not for jobs).
    pub catalog: bool,
}

/// Memory a session may use unless told otherwise: enough for the store's queries,
/// little enough that a runaway query leaves a 24 GiB machine alive.
pub const DEFAULT_MEMORY_LIMIT: ByteSize = ByteSize(4 << 30);

/// Time a query may run unless told otherwise.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(300);

/// Bounds on what one query of a session may use. Every session has them (the
/// defaults unless [`Store::session_with_limits`] says otherwise).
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
    fn runtime(&self) -> Result<Arc<RuntimeEnv>, StoreError> {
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

/// A number of bytes, read as `4GiB`, `512MB`, `2G` or `1048576` and shown as `4 GiB`.
/// `KB`/`MB`/`GB`/`TB` are powers of 1000; `KiB`/`MiB`/`GiB`/`TiB` and the bare
/// `K`/`M`/`G`/`T` powers of 1024.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct ByteSize(pub u64);

const BINARY_UNITS: [(&str, u64); 4] = [
    ("TiB", 1 << 40),
    ("GiB", 1 << 30),
    ("MiB", 1 << 20),
    ("KiB", 1 << 10),
];
const DECIMAL_UNITS: [(&str, u64); 4] = [
    ("TB", 1_000_000_000_000),
    ("GB", 1_000_000_000),
    ("MB", 1_000_000),
    ("KB", 1_000),
];

impl ByteSize {
    /// The size in bytes as a `usize` (saturated; sizes are at most [`ByteSize::MAX`]).
    pub fn bytes(self) -> usize {
        usize::try_from(self.0).unwrap_or(usize::MAX)
    }

    /// The largest size accepted: 1 EiB, far beyond any machine's memory or disk,
    /// and exact in every integer type a limit is converted to.
    pub const MAX: ByteSize = ByteSize(1 << 60);
}

impl FromStr for ByteSize {
    type Err = StoreError;
    fn from_str(s: &str) -> Result<Self, StoreError> {
        let bad = || StoreError::InvalidSize(s.to_string());
        let t = s.trim();
        let split = t
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(t.len());
        let (num, unit) = t.split_at(split);
        let num: f64 = num.parse().map_err(|_| bad())?;
        let unit = unit.trim().to_ascii_lowercase();
        let scale: u64 = match unit.as_str() {
            "" | "b" => 1,
            "k" | "kib" => 1 << 10,
            "m" | "mib" => 1 << 20,
            "g" | "gib" => 1 << 30,
            "t" | "tib" => 1 << 40,
            "kb" => 1_000,
            "mb" => 1_000_000,
            "gb" => 1_000_000_000,
            "tb" => 1_000_000_000_000,
            _ => return Err(bad()),
        };
        let bytes = (num * scale as f64).round();
        if bytes > ByteSize::MAX.0 as f64 {
            return Err(StoreError::SizeTooLarge {
                given: s.to_string(),
                max: ByteSize::MAX,
            });
        }
        if bytes < 1.0 {
            return Err(StoreError::SizeTooSmall(s.to_string()));
        }
        Ok(ByteSize(bytes as u64))
    }
}

impl fmt::Display for ByteSize {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.0;
        // The largest unit that shows `n` exactly with at most one decimal.
        let mut units: Vec<_> = BINARY_UNITS.iter().chain(&DECIMAL_UNITS).collect();
        units.sort_by_key(|(_, u)| std::cmp::Reverse(*u));
        let exact = units
            .iter()
            .find(|(_, u)| n >= *u && (u128::from(n) * 10) % u128::from(*u) == 0);
        let (name, u) = match exact {
            Some((name, u)) => (*name, *u),
            None => match BINARY_UNITS.iter().find(|(_, u)| n >= *u) {
                Some((name, u)) => (*name, *u),
                None => return write!(f, "{n} B"),
            },
        };
        if n.is_multiple_of(u) {
            write!(f, "{} {name}", n / u)
        } else {
            write!(f, "{:.1} {name}", n as f64 / u as f64)
        }
    }
}

/// The longest duration [`parse_duration`] accepts, in hours (over a century).
pub const MAX_DURATION_HOURS: f64 = 1_000_000.0;

/// Reads a duration: plain seconds (`300`, `1.5`) or amounts with units, as in
/// `500ms`, `30s`, `5m`, `1h`, `1m30s`.
pub fn parse_duration(s: &str) -> Result<Duration, StoreError> {
    let bad = || StoreError::InvalidDuration(s.to_string());
    let t = s.trim();
    let mut total = 0.0;
    let mut rest = t;
    let mut first = true;
    while !rest.is_empty() {
        let split = rest
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(rest.len());
        let (num, tail) = rest.split_at(split);
        let num: f64 = num.parse().map_err(|_| bad())?;
        let tail = tail.trim_start();
        let unit_len = tail
            .find(|c: char| !c.is_ascii_alphabetic())
            .unwrap_or(tail.len());
        let (unit, tail) = tail.split_at(unit_len);
        let scale = match unit {
            "" if first && tail.is_empty() => 1.0,
            "ms" => 0.001,
            "s" | "sec" | "secs" => 1.0,
            "m" | "min" | "mins" => 60.0,
            "h" | "hr" | "hrs" => 3600.0,
            _ => return Err(bad()),
        };
        total += num * scale;
        rest = tail.trim_start();
        first = false;
    }
    if total > MAX_DURATION_HOURS * 3600.0 {
        return Err(StoreError::DurationTooLong {
            given: s.to_string(),
            max: format!("{MAX_DURATION_HOURS}h"),
        });
    }
    if total <= 0.0 {
        return Err(StoreError::DurationNotPositive(s.to_string()));
    }
    Ok(Duration::from_secs_f64(total))
}

impl Store {
    /// A DataFusion session over the store: `episodes`, `steps`, `raw_steps` and the
    /// `transitions` view. Tables not written yet appear empty with their schema.
    /// Queries are bounded by the default [`QueryLimits`].
    pub async fn session(&self, opts: SessionOptions) -> Result<SessionContext, StoreError> {
        Ok(self.session_with_versions(opts).await?.0)
    }

    /// [`Store::session`], plus the Delta version of each table it reads (`None`:
    /// never written). The session reads exactly those versions, so a job that
    /// records them records what it read.
    pub async fn session_with_versions(
        &self,
        opts: SessionOptions,
    ) -> Result<(SessionContext, BTreeMap<String, Option<u64>>), StoreError> {
        self.session_with_limits(opts, QueryLimits::default()).await
    }

    /// [`Store::session_with_versions`] with the given bounds on each query.
    pub async fn session_with_limits(
        &self,
        opts: SessionOptions,
        limits: QueryLimits,
    ) -> Result<(SessionContext, BTreeMap<String, Option<u64>>), StoreError> {
        let config = session_config(&opts, limits);
        let ctx = SessionContext::new_with_config_rt(config, limits.runtime()?);
        let mut versions = BTreeMap::new();
        for (table, as_name, schema) in served_tables() {
            let v = self.register(&ctx, table, as_name, schema).await?;
            versions.insert(table.to_string(), v);
        }
        if opts.catalog {
            let banks = CatalogTable::new(self.clone(), Catalog::Banks, banks_schema());
            ctx.register_table(BANKS, Arc::new(banks))?;
            let runs = CatalogTable::new(self.clone(), Catalog::Runs, runs_schema());
            ctx.register_table(RUNS, Arc::new(runs))?;
            let evals = CatalogTable::new(self.clone(), Catalog::Evals, evals_schema());
            ctx.register_table(EVALS, Arc::new(evals))?;
            let rebuilds = CatalogTable::new(self.clone(), Catalog::Rebuilds, rebuilds_schema());
            ctx.register_table(REBUILDS, Arc::new(rebuilds))?;
        }
        register_views(&ctx, &opts).await?;
        Ok((ctx, versions))
    }

    /// The `banks` table: one row per published snapshot, from the manifests.
    pub(crate) async fn banks_table(&self) -> Result<MemTable, StoreError> {
        let entries = self.bank_catalog().await?;
        let schema = banks_schema();
        let m = |f: fn(&CatalogEntry) -> String| -> ArrayRef {
            Arc::new(StringArray::from(entries.iter().map(f).collect::<Vec<_>>()))
        };
        let n = |f: fn(&CatalogEntry) -> usize| -> ArrayRef {
            Arc::new(Int64Array::from(
                entries.iter().map(|e| f(e) as i64).collect::<Vec<_>>(),
            ))
        };
        let mut tags = ListBuilder::new(StringBuilder::new());
        for e in &entries {
            for t in &e.tags {
                tags.values().append_value(t);
            }
            tags.append(true);
        }
        let tags = tags.finish();
        let columns: Vec<ArrayRef> = vec![
            m(|e| e.manifest.name.clone()),
            m(|e| e.manifest.id.to_string()),
            m(|e| e.manifest.lineage.created_at.clone()),
            Arc::new(tags),
            m(|e| e.manifest.protocol.to_string()),
            m(|e| e.manifest.selection.dataset.clone()),
            m(|e| e.manifest.encoder_id.to_string()),
            m(|e| e.manifest.alignment.to_string()),
            n(|e| e.manifest.counts.train_episodes),
            n(|e| e.manifest.counts.val_episodes),
            n(|e| e.manifest.counts.train_transitions),
            n(|e| e.manifest.counts.val_transitions),
            n(|e| e.manifest.counts.served),
            n(|e| e.manifest.payload.bytes as usize),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns)
            .map_err(|e| StoreError::Column(format!("banks table: {e}")))?;
        Ok(MemTable::try_new(schema, vec![vec![batch]])?)
    }

    /// The `runs` table: one row per finished run, from the run manifests.
    pub(crate) async fn runs_table(&self) -> Result<MemTable, StoreError> {
        let runs = self.run_manifests().await?;
        let schema = runs_schema();
        let s = |f: fn(&RunManifest) -> String| -> ArrayRef {
            Arc::new(StringArray::from(runs.iter().map(f).collect::<Vec<_>>()))
        };
        let i = |f: fn(&RunManifest) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(runs.iter().map(f).collect::<Vec<_>>()))
        };
        let x = |f: fn(&RunManifest) -> f64| -> ArrayRef {
            Arc::new(Float64Array::from(runs.iter().map(f).collect::<Vec<_>>()))
        };
        let mut dims = ListBuilder::new(Float64Builder::new());
        for r in &runs {
            dims.values().append_slice(&r.metrics.val_mse_per_dim);
            dims.append(true);
        }
        let columns: Vec<ArrayRef> = vec![
            s(|r| r.id.to_string()),
            s(|r| r.created_at.clone()),
            s(|r| r.kind.clone()),
            s(|r| r.model.clone()),
            s(|r| r.bank.name.clone()),
            s(|r| r.bank.id.to_string()),
            s(|r| r.bank.protocol.to_string()),
            s(|r| r.bank.encoder_id.to_string()),
            i(|r| r.seed as i64),
            i(|r| r.metrics.epochs as i64),
            i(|r| r.metrics.best_epoch as i64),
            x(|r| r.metrics.best_val_mse),
            Arc::new(dims.finish()),
            x(|r| r.metrics.final_train_mse),
            s(|r| r.device.clone()),
            x(|r| r.wall_seconds),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns)
            .map_err(|e| StoreError::Column(format!("runs table: {e}")))?;
        Ok(MemTable::try_new(schema, vec![vec![batch]])?)
    }

    /// The `rebuilds` table: one row per finished rebuild, from the reports.
    pub(crate) async fn rebuilds_table(&self) -> Result<MemTable, StoreError> {
        let rows = self.rebuild_records().await?;
        let schema = rebuilds_schema();
        let s = |f: fn(&RebuildRecord) -> String| -> ArrayRef {
            Arc::new(StringArray::from(rows.iter().map(f).collect::<Vec<_>>()))
        };
        let i = |f: fn(&RebuildRecord) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(rows.iter().map(f).collect::<Vec<_>>()))
        };
        let columns: Vec<ArrayRef> = vec![
            s(|r| r.id.clone()),
            s(|r| r.started_at.clone()),
            Arc::new(Float64Array::from(
                rows.iter().map(|r| r.seconds).collect::<Vec<_>>(),
            )),
            s(|r| r.owner.clone()),
            i(|r| r.files_seen as i64),
            i(|r| r.files_ingested.len() as i64),
            i(|r| r.files_failed.len() as i64),
            i(|r| r.episodes_added as i64),
            i(|r| r.steps_added as i64),
            i(|r| r.features_added as i64),
            i(|r| r.banks.iter().filter(|b| b.published).count() as i64),
            s(|r| serde_json::to_string(r).expect("a rebuild record serialises")),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns)
            .map_err(|e| StoreError::Column(format!("rebuilds table: {e}")))?;
        Ok(MemTable::try_new(schema, vec![vec![batch]])?)
    }

    /// The `evals` table: one row per evaluated episode, from the eval manifests.
    pub(crate) async fn evals_table(&self) -> Result<MemTable, StoreError> {
        let evals = self.eval_manifests().await?;
        let rows: Vec<(&EvalManifest, &EvalEpisode)> = evals
            .iter()
            .flat_map(|m| m.episodes.iter().map(move |e| (m, e)))
            .collect();
        let schema = evals_schema();
        let s = |f: fn(&EvalManifest, &EvalEpisode) -> String| -> ArrayRef {
            Arc::new(StringArray::from(
                rows.iter().map(|(m, e)| f(m, e)).collect::<Vec<_>>(),
            ))
        };
        let i = |f: fn(&EvalManifest, &EvalEpisode) -> i64| -> ArrayRef {
            Arc::new(Int64Array::from(
                rows.iter().map(|(m, e)| f(m, e)).collect::<Vec<_>>(),
            ))
        };
        let columns: Vec<ArrayRef> = vec![
            s(|m, _| m.id.to_string()),
            s(|m, _| m.created_at.clone()),
            s(|m, _| m.subject.run_id.to_string()),
            s(|m, _| m.subject.model.clone()),
            s(|m, _| m.subject.bank_id.to_string()),
            s(|m, _| m.subject.world_model.clone()),
            s(|m, _| m.suite.clone()),
            i(|_, e| e.task as i64),
            i(|_, e| e.init_state as i64),
            i(|m, _| m.seed as i64),
            Arc::new(BooleanArray::from(
                rows.iter().map(|(_, e)| e.success).collect::<Vec<_>>(),
            )),
            i(|_, e| e.steps as i64),
            Arc::new(Float64Array::from(
                rows.iter()
                    .map(|(_, e)| e.episode_return)
                    .collect::<Vec<_>>(),
            )),
            Arc::new(StringArray::from(
                rows.iter()
                    .map(|(_, e)| e.failure.clone())
                    .collect::<Vec<_>>(),
            )),
        ];
        let batch = RecordBatch::try_new(schema.clone(), columns)
            .map_err(|e| StoreError::Column(format!("evals table: {e}")))?;
        Ok(MemTable::try_new(schema, vec![vec![batch]])?)
    }

    async fn register(
        &self,
        ctx: &SessionContext,
        table: &str,
        as_name: &str,
        schema: SchemaRef,
    ) -> Result<Option<u64>, StoreError> {
        let (provider, version): (Arc<dyn TableProvider>, _) =
            match self.current_table(table).await? {
                Some(t) => {
                    t.update_datafusion_session(&ctx.state())
                        .map_err(|e| StoreError::delta(table, e))?;
                    let v = t.version();
                    (t.table_provider().await?, v)
                }
                None => (Arc::new(MemTable::try_new(schema, vec![vec![]])?), None),
            };
        ctx.register_table(as_name, provider)?;
        Ok(version)
    }
}

/// Whether the session's `raw_steps` holds rows of episodes that have no committed
/// `episodes` row (an ingest that died between its two commits). Every committed
/// episode has all its `n_steps` steps, each once, so there are none exactly when
/// the step count equals the episodes' total.
pub async fn has_uncommitted_steps(ctx: &SessionContext) -> Result<bool, StoreError> {
    let q = format!(
        "SELECT (SELECT count(*) FROM {RAW_STEPS}) AS steps, \
                (SELECT coalesce(sum({n}), 0) FROM {EPISODES}) AS committed",
        n = raid_schemas::columns::episodes::N_STEPS
    );
    let batches = ctx.sql(&q).await?.collect().await?;
    let batch = batches
        .first()
        .ok_or_else(|| StoreError::Column("step counts: no row".into()))?;
    let steps = crate::columns::i64s(batch, "steps")?.value(0);
    let committed = crate::columns::i64s(batch, "committed")?.value(0);
    Ok(steps != committed)
}

/// The Delta tables every session serves: each table, the name it is served under
/// and its schema (what a table not written yet shows).
pub(crate) fn served_tables() -> [(&'static str, &'static str, SchemaRef); 5] {
    [
        (EPISODES, EPISODES, episodes_schema()),
        (SOURCES, RAW_SOURCES, sources_schema()),
        (STEPS, RAW_STEPS, steps_schema()),
        (FEATURES, FEATURES, features_read_schema()),
        (EPISODE_STATS, EPISODE_STATS, episode_stats_schema()),
    ]
}

/// The configuration of every raidstore session: tables in `raidstore.public`, the
/// information schema on, `opts`' batch size, and `limits` for [`QueryLimits::of`].
pub fn session_config(opts: &SessionOptions, limits: QueryLimits) -> SessionConfig {
    let config = SessionConfig::new()
        .with_information_schema(true)
        .with_default_catalog_and_schema("raidstore", "public")
        .with_extension(Arc::new(limits));
    match opts.batch_size {
        Some(n) => config.with_batch_size(n),
        None => config,
    }
}

/// Creates the `steps`, `sources` and `transitions` views over the session's
/// `raw_steps`, `raw_sources` and `episodes` (and `features`, when `opts` names an encoder).
pub(crate) async fn register_views(
    ctx: &SessionContext,
    opts: &SessionOptions,
) -> Result<(), StoreError> {
    ctx.sql(&steps_view_sql(has_uncommitted_steps(ctx).await?))
        .await?;
    ctx.sql(&sources_view_sql()).await?;
    let features = opts.encoder.as_deref().map(|id| FeatureChoice {
        encoder_id: id,
        camera: opts.camera.as_deref().unwrap_or(DEFAULT_CAMERA),
    });
    ctx.sql(&transitions_view_sql(opts.alignment, features))
        .await?;
    Ok(())
}

/// SQL of the `steps` view: the raw steps, filtered to committed episodes only when
/// the session holds any that are not ([`has_uncommitted_steps`]), so a query of
/// a store without them pays no semi-join.
fn steps_view_sql(filter_uncommitted: bool) -> String {
    let filter = if filter_uncommitted {
        format!(" WHERE episode_id IN (SELECT episode_id FROM {EPISODES})")
    } else {
        String::new()
    };
    format!("CREATE VIEW {STEPS} AS SELECT * FROM {RAW_STEPS}{filter}")
}

/// SQL of the `sources` view: the sources whose episodes are committed.
fn sources_view_sql() -> String {
    let sha = raid_schemas::columns::sources::SOURCE_SHA256;
    format!(
        "CREATE VIEW {SOURCES} AS SELECT * FROM {RAW_SOURCES} \
         WHERE {sha} IN (SELECT {sha} FROM {EPISODES})"
    )
}

/// Which features the `transitions` view pairs with each transition.
#[derive(Debug, Clone, Copy)]
pub struct FeatureChoice<'a> {
    /// Encoder id (already resolved from a name).
    pub encoder_id: &'a str,
    /// Camera the features were computed from.
    pub camera: &'a str,
}

/// SQL of the `transitions` view: one row per consecutive pair (t, t+1) within an
/// episode, carrying the action chosen by `alignment` (see [`Alignment`]) and, when
/// `features` is given, `feat_t`/`feat_next` (null where a step has no feature yet).
pub fn transitions_view_sql(alignment: Alignment, features: Option<FeatureChoice>) -> String {
    let a = match alignment {
        Alignment::Next => "n",
        Alignment::Same => "s",
    };
    let (feat_cols, feat_joins) = match features {
        None => (String::new(), String::new()),
        Some(f) => {
            let sel = format!(
                "(SELECT episode_id, step, feat FROM {FEATURES} \
                 WHERE encoder_id = '{}' AND camera = '{}')",
                sql_literal(f.encoder_id),
                sql_literal(f.camera)
            );
            (
                ", ft.feat AS feat_t, fn.feat AS feat_next".to_string(),
                format!(
                    " LEFT JOIN {sel} ft ON ft.episode_id = s.episode_id AND ft.step = s.step \
                      LEFT JOIN {sel} fn ON fn.episode_id = n.episode_id AND fn.step = n.step"
                ),
            )
        }
    };
    format!(
        "CREATE VIEW {TRANSITIONS} AS \
         SELECT s.episode_id, s.step, n.step AS next_step, e.task_index AS task, e.task_name, \
                {a}.action AS action, {a}.step AS action_step, '{align}' AS alignment{feat_cols} \
         FROM {RAW_STEPS} s \
         JOIN {RAW_STEPS} n ON n.episode_id = s.episode_id AND n.step = s.step + 1 \
         JOIN {EPISODES} e ON e.episode_id = s.episode_id{feat_joins}",
        align = alignment.as_str()
    )
}

/// `s` with single quotes doubled, for use inside a SQL string literal.
pub fn sql_literal(s: &str) -> String {
    s.replace('\'', "''")
}

/// The predicate `column IN ('v1', 'v2', ...)`, every value quoted and escaped
/// (`FALSE` for no values, which SQL's empty `IN ()` cannot say).
pub fn sql_in_list<S: AsRef<str>>(column: &str, values: &[S]) -> String {
    if values.is_empty() {
        return "FALSE".to_string();
    }
    let quoted: Vec<String> = values
        .iter()
        .map(|v| format!("'{}'", sql_literal(v.as_ref())))
        .collect();
    format!("{column} IN ({})", quoted.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn catalog_tables_read_manifests_only_when_a_query_scans_them() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().display().to_string()).unwrap();
        let id = "ab".repeat(32);
        let path = format!("banks/b/{id}/manifest.json");
        store.put_object(&path, b"not json".to_vec()).await.unwrap();
        let opts = SessionOptions {
            catalog: true,
            ..Default::default()
        };
        // Opening the session and querying other tables reads no manifest...
        let ctx = store.session(opts).await.unwrap();
        crate::output::query_read_only(&ctx, "SELECT count(*) FROM episodes")
            .await
            .unwrap();
        // ...a scan of `banks` does, and sees the broken one.
        let err = crate::output::query_read_only(&ctx, "SELECT * FROM banks")
            .await
            .unwrap_err()
            .to_string();
        assert!(err.contains("manifest.json"), "{err}");
    }

    #[test]
    fn in_lists_quote_and_escape_every_value() {
        assert_eq!(sql_in_list("id", &["a", "o'k"]), "id IN ('a', 'o''k')");
        assert_eq!(sql_in_list::<&str>("id", &[]), "FALSE");
    }

    #[test]
    fn sizes_read_in_decimal_and_binary_units() {
        let b = |s: &str| s.parse::<ByteSize>().map(|b| b.0).ok();
        assert_eq!(b("4GiB"), Some(4 << 30));
        assert_eq!(b("2G"), Some(2 << 30));
        assert_eq!(b("512MB"), Some(512_000_000));
        assert_eq!(b("512 mib"), Some(512 << 20));
        assert_eq!(b("1.5GiB"), Some(3 << 29));
        assert_eq!(b("1048576"), Some(1 << 20));
        for bad in ["", "GiB", "4 parsecs", "0", "-1G"] {
            assert!(b(bad).is_none(), "{bad}");
        }
        let e = |s: &str| s.parse::<ByteSize>().unwrap_err().to_string();
        assert_eq!(
            e("4 parsecs"),
            "invalid size `4 parsecs` (expected e.g. 4GiB, 512MB, 1048576)"
        );
        assert_eq!(e("0"), "invalid size `0`: must be at least one byte");
    }

    #[test]
    fn oversized_sizes_and_durations_are_too_large_not_too_small() {
        let e = "99999999999999999999GiB".parse::<ByteSize>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid size `99999999999999999999GiB`: too large (at most 1048576 TiB)"
        );
        assert_eq!("1048576TiB".parse::<ByteSize>().ok(), Some(ByteSize::MAX));
        assert!("1048577TiB".parse::<ByteSize>().is_err());
        let e = parse_duration("99999999999999h").unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid duration `99999999999999h`: too long (at most 1000000h)"
        );
        assert!(parse_duration("1000000h").is_ok());
        assert!(parse_duration("1000001h").is_err());
    }

    #[test]
    fn sizes_show_in_the_unit_they_are_exact_in() {
        assert_eq!(DEFAULT_MEMORY_LIMIT.to_string(), "4 GiB");
        assert_eq!(ByteSize(512_000_000).to_string(), "512 MB");
        assert_eq!(ByteSize(1536 << 20).to_string(), "1.5 GiB");
        assert_eq!(ByteSize(100).to_string(), "100 B");
        let s = ByteSize(3 << 29);
        assert_eq!(s.to_string().parse::<ByteSize>().ok(), Some(s));
    }

    #[test]
    fn durations_read_as_seconds_or_with_units() {
        let d = |s: &str| parse_duration(s).ok();
        assert_eq!(d("300"), Some(Duration::from_secs(300)));
        assert_eq!(d("30s"), Some(Duration::from_secs(30)));
        assert_eq!(d("5m"), Some(Duration::from_secs(300)));
        assert_eq!(d("1h30m"), Some(Duration::from_secs(5400)));
        assert_eq!(d("1m 30s"), Some(Duration::from_secs(90)));
        assert_eq!(d("500ms"), Some(Duration::from_millis(500)));
        assert_eq!(d("1.5"), Some(Duration::from_millis(1500)));
        for bad in ["", "0", "soon", "5 fortnights", "1m30", "-3s"] {
            assert!(d(bad).is_none(), "{bad}");
        }
        let e = |s: &str| parse_duration(s).unwrap_err().to_string();
        assert_eq!(
            e("soon"),
            "invalid duration `soon` (expected e.g. 300, 30s, 5m, 1h30m)"
        );
        assert_eq!(e("0"), "invalid duration `0`: must be more than zero");
    }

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
