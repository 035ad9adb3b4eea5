//! Per-episode statistics: computed from `steps` for every committed episode that
//! has none yet, and written to `episode_stats` in one commit.

use crate::error::StatsError;
use crate::histogram::SCHEME;
use crate::summary::DimStats;
use deltalake::arrow::array::{
    ArrayRef, Float64Array, Int32Array, Int64Array, ListArray, StringArray,
};
use deltalake::arrow::datatypes::{Int32Type, Int64Type};
use deltalake::arrow::record_batch::RecordBatch;
use futures::StreamExt;
use raid_schemas::columns::{episode_stats as st, episodes as e, steps as s};
use raid_schemas::layout::{EPISODES, EPISODE_STATS};
use raid_schemas::schema::episode_stats_schema;
use raid_store::columns::{f64_lists, f64_row, strings};
use raid_store::datafusion::prelude::SessionContext;
use raid_store::fault;
use raid_store::output::query_read_only;
use raid_store::session::{sql_in_list, RAW_STEPS};
use raid_store::{Appended, Claim, SessionOptions, Store};
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// Step columns summarised per episode: the action and the proprioception.
pub const FIELDS: &[&str] = &[s::ACTION, s::JOINT_STATES, s::GRIPPER_STATES, s::EE_STATES];

/// Statistics of one episode: per field, one [`DimStats`] per dimension.
pub type EpisodeStats = BTreeMap<String, Vec<DimStats>>;

/// The claim every `episode_stats` commit carries: writers of statistics take turns,
/// and one that finds another's commit since its plan plans again.
const STATS_CLAIM: &str = "raidstore.stats.episode_stats";

/// Computes and commits statistics for every committed episode without them.
/// Returns the number of episodes added. Two runs at once add each episode once.
pub async fn fill_missing(store: &Store) -> Result<usize, StatsError> {
    loop {
        // The claim is read before the plan, so any commit the plan did not see
        // makes the append below stale.
        let mut claim = Claim::new(
            STATS_CLAIM,
            store.claim_version(EPISODE_STATS, STATS_CLAIM).await?,
        );
        let ctx = store
            .session(SessionOptions {
                batch_size: Some(4096),
                ..Default::default()
            })
            .await?;
        let ids = episodes_without_stats(&ctx).await?;
        if ids.is_empty() {
            return Ok(0);
        }
        let batch = stats_rows(&ctx, &ids).await?.into_batch()?;
        fault::pause_at(fault::STATS_BEFORE_COMMIT);
        let meta = HashMap::from([(
            "operation".to_string(),
            serde_json::json!("raidstore stats"),
        )]);
        match store
            .append_claimed(EPISODE_STATS, &mut claim, vec![batch], meta)
            .await?
        {
            Appended::Committed(_) => return Ok(ids.len()),
            Appended::Stale(_) => {
                tracing::debug!("episode_stats changed since the plan; planning again")
            }
        }
    }
}

/// Committed episodes without statistics, sorted.
async fn episodes_without_stats(ctx: &SessionContext) -> Result<Vec<String>, StatsError> {
    let q = format!(
        "SELECT {id} FROM {EPISODES} WHERE {id} NOT IN (SELECT DISTINCT {sid} FROM {EPISODE_STATS})",
        id = e::EPISODE_ID,
        sid = st::EPISODE_ID
    );
    let mut ids = Vec::new();
    for b in query_read_only(ctx, &q).await? {
        let col = strings(&b, e::EPISODE_ID)?;
        ids.extend(col.iter().flatten().map(str::to_string));
    }
    ids.sort();
    Ok(ids)
}

/// Statistics rows of the episodes `ids`, read from their steps.
async fn stats_rows(ctx: &SessionContext, ids: &[String]) -> Result<StatsRows, StatsError> {
    let q = format!(
        "SELECT {}, {} FROM {RAW_STEPS} WHERE {}",
        s::EPISODE_ID,
        FIELDS.join(", "),
        sql_in_list(s::EPISODE_ID, ids)
    );
    // Values per episode, field, dimension.
    let mut values: HashMap<String, BTreeMap<String, Vec<Vec<f64>>>> = HashMap::new();
    let mut stream = ctx.sql(&q).await?.execute_stream().await?;
    while let Some(b) = stream.next().await {
        let b = b?;
        let eps = strings(&b, s::EPISODE_ID)?;
        let cols: Vec<ListArray> = FIELDS
            .iter()
            .map(|f| f64_lists(&b, f))
            .collect::<Result<_, _>>()?;
        for i in 0..b.num_rows() {
            let ep = values.entry(eps.value(i).to_string()).or_default();
            for (field, col) in FIELDS.iter().zip(&cols) {
                let Some(row) = f64_row(col, i) else { continue };
                let dims = ep.entry(field.to_string()).or_default();
                if dims.len() < row.len() {
                    dims.resize(row.len(), Vec::new());
                }
                for (d, v) in row.into_iter().enumerate() {
                    dims[d].push(v);
                }
            }
        }
    }
    let mut rows = StatsRows::default();
    for id in ids {
        let Some(fields) = values.get(id) else {
            continue;
        };
        for (field, dims) in fields {
            for (d, vals) in dims.iter().enumerate() {
                rows.push(id, field, d as i32, &DimStats::of(vals));
            }
        }
    }
    Ok(rows)
}

/// Column buffers of `episode_stats` rows.
#[derive(Default)]
struct StatsRows {
    episode: Vec<String>,
    field: Vec<String>,
    dim: Vec<i32>,
    count: Vec<i64>,
    mean: Vec<f64>,
    m2: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    bins: Vec<Option<Vec<Option<i32>>>>,
    counts: Vec<Option<Vec<Option<i64>>>>,
}

impl StatsRows {
    fn push(&mut self, episode: &str, field: &str, dim: i32, d: &DimStats) {
        self.episode.push(episode.to_string());
        self.field.push(field.to_string());
        self.dim.push(dim);
        self.count.push(d.moments.count as i64);
        self.mean.push(d.moments.mean);
        self.m2.push(d.moments.m2);
        self.min.push(d.moments.min);
        self.max.push(d.moments.max);
        self.bins
            .push(Some(d.hist.counts.keys().map(|b| Some(*b)).collect()));
        self.counts.push(Some(
            d.hist.counts.values().map(|c| Some(*c as i64)).collect(),
        ));
    }

    fn into_batch(self) -> Result<RecordBatch, StatsError> {
        let n = self.episode.len();
        let cols: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from(self.episode)),
            Arc::new(StringArray::from(self.field)),
            Arc::new(Int32Array::from(self.dim)),
            Arc::new(Int64Array::from(self.count)),
            Arc::new(Float64Array::from(self.mean)),
            Arc::new(Float64Array::from(self.m2)),
            Arc::new(Float64Array::from(self.min)),
            Arc::new(Float64Array::from(self.max)),
            Arc::new(StringArray::from(vec![SCHEME; n])),
            Arc::new(ListArray::from_iter_primitive::<Int32Type, _, _>(self.bins)),
            Arc::new(ListArray::from_iter_primitive::<Int64Type, _, _>(
                self.counts,
            )),
        ];
        Ok(RecordBatch::try_new(episode_stats_schema(), cols)?)
    }
}
