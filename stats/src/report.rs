//! Statistics of a selection of episodes, merged from `episode_stats`.

use crate::error::StatsError;
use crate::histogram::{Histogram, SCHEME};
use crate::moments::Moments;
use crate::summary::{DimStats, DimSummary, QUANTILES, STD_FLOOR};
use deltalake::arrow::array::{ArrayRef, AsArray, Int64Array, ListArray, RecordBatch, StringArray};
use deltalake::arrow::compute::cast;
use deltalake::arrow::datatypes::{DataType, Field, Float64Type, Int32Type, Int64Type};
use deltalake::datafusion::prelude::SessionContext;
use raid_schemas::columns::{episode_stats as st, episodes as e};
use raid_schemas::layout::{EPISODES, EPISODE_STATS};
use raid_store::columns::{i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::sql_literal;
use raid_store::{SessionOptions, Store};
use serde::Serialize;
use std::collections::{BTreeMap, HashSet};
use std::fmt;
use std::sync::Arc;

/// Merged statistics of the selected episodes, per field and dimension.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StatsReport {
    /// Dataset selected (`None`: all).
    pub dataset: Option<String>,
    /// Extra SQL filter over `episodes`, as given.
    pub filter: Option<String>,
    /// Episodes merged.
    pub episodes: usize,
    /// Per field, one summary per dimension.
    pub fields: BTreeMap<String, Vec<DimSummary>>,
    /// The std floor applied (see [`STD_FLOOR`]).
    pub std_floor: f64,
}

/// Merges the statistics of every episode matching `dataset` and the SQL `filter`
/// over `episodes` (e.g. `task_index < 5`).
pub async fn dataset_stats(
    store: &Store,
    dataset: Option<&str>,
    filter: Option<&str>,
) -> Result<StatsReport, StatsError> {
    let mut conds = Vec::new();
    if let Some(d) = dataset {
        conds.push(format!("{} = '{}'", e::DATASET, sql_literal(d)));
    }
    if let Some(f) = filter {
        conds.push(format!("({f})"));
    }
    let selection = format!(
        "SELECT {} FROM {EPISODES}{}",
        e::EPISODE_ID,
        if conds.is_empty() {
            String::new()
        } else {
            format!(" WHERE {}", conds.join(" AND "))
        }
    );
    let ctx = store.session(SessionOptions::default()).await?;
    let (episodes, merged) = merged_stats(&ctx, &selection).await?;
    Ok(StatsReport {
        dataset: dataset.map(str::to_string),
        filter: filter.map(str::to_string),
        episodes,
        fields: merged
            .into_iter()
            .map(|(f, dims)| (f, dims.iter().map(DimStats::summary).collect()))
            .collect(),
        std_floor: STD_FLOOR,
    })
}

/// Merged statistics of the episodes `selection` (a SQL query returning
/// `episode_id`) selects, merged in episode-id order; also the episode count.
/// Reads `episode_stats` through `ctx`, so a caller that pinned table versions
/// (a bank build) reads the statistics at those versions too.
pub async fn merged_stats(
    ctx: &SessionContext,
    selection: &str,
) -> Result<(usize, BTreeMap<String, Vec<DimStats>>), StatsError> {
    let q = format!(
        "SELECT * FROM {EPISODE_STATS} WHERE {} IN ({selection}) ORDER BY {}, {}, {}",
        st::EPISODE_ID,
        st::EPISODE_ID,
        st::FIELD,
        st::DIM
    );
    let mut out: BTreeMap<String, Vec<DimStats>> = BTreeMap::new();
    let mut episodes = HashSet::new();
    for b in query_read_only(ctx, &q).await? {
        let rows = StatsRows::of(&b)?;
        for i in 0..b.num_rows() {
            let (episode, field, dim, d) = rows.row(i)?;
            episodes.insert(episode.to_string());
            let dims = out.entry(field.to_string()).or_default();
            if dims.len() <= dim {
                dims.resize(dim + 1, DimStats::default());
            }
            dims[dim].merge(&d);
        }
    }
    Ok((episodes.len(), out))
}

/// The columns of one batch of `episode_stats` rows, cast to the types merged.
struct StatsRows {
    episode: StringArray,
    field: StringArray,
    dim: Int64Array,
    count: Int64Array,
    mean: Vec<f64>,
    m2: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    scheme: StringArray,
    bins: ListArray,
    counts: ListArray,
}

impl StatsRows {
    /// Reads the columns of batch `b`.
    fn of(b: &RecordBatch) -> Result<Self, StatsError> {
        let list = |t: DataType| DataType::List(Arc::new(Field::new("item", t, true)));
        let f64col = |name: &str| -> Result<Vec<f64>, StatsError> {
            let c = cast(column(b, name)?, &DataType::Float64)?;
            Ok(c.as_primitive::<Float64Type>().values().to_vec())
        };
        Ok(StatsRows {
            episode: strings(b, st::EPISODE_ID)?,
            field: strings(b, st::FIELD)?,
            dim: i64s(b, st::DIM)?,
            count: i64s(b, st::COUNT)?,
            mean: f64col(st::MEAN)?,
            m2: f64col(st::M2)?,
            min: f64col(st::MIN)?,
            max: f64col(st::MAX)?,
            scheme: strings(b, st::HIST_SCHEME)?,
            bins: cast(column(b, st::HIST_BINS)?, &list(DataType::Int32))?
                .as_list::<i32>()
                .clone(),
            counts: cast(column(b, st::HIST_COUNTS)?, &list(DataType::Int64))?
                .as_list::<i32>()
                .clone(),
        })
    }

    /// Row `i`: its episode, field, dimension and statistics.
    fn row(&self, i: usize) -> Result<(&str, &str, usize, DimStats), StatsError> {
        let (episode, scheme) = (self.episode.value(i), self.scheme.value(i));
        if scheme != SCHEME {
            return Err(StatsError::OtherScheme {
                episode: episode.to_string(),
                found: scheme.to_string(),
                expected: SCHEME,
            });
        }
        let hist = Histogram::from_pairs(
            self.bins.value(i).as_primitive::<Int32Type>().values(),
            self.counts.value(i).as_primitive::<Int64Type>().values(),
        );
        let d = DimStats {
            moments: Moments {
                count: self.count.value(i).max(0) as u64,
                mean: self.mean[i],
                m2: self.m2[i],
                min: self.min[i],
                max: self.max[i],
            },
            hist,
        };
        let dim = self.dim.value(i).max(0) as usize;
        Ok((episode, self.field.value(i), dim, d))
    }
}

/// Column `name` of a batch of `episode_stats` rows.
fn column<'a>(b: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef, StatsError> {
    b.column_by_name(name)
        .ok_or_else(|| StatsError::MissingColumn {
            table: EPISODE_STATS.to_string(),
            column: name.to_string(),
        })
}

impl fmt::Display for StatsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "statistics of {} episode(s){}{} (population std; std floored at {})",
            self.episodes,
            self.dataset
                .as_ref()
                .map(|d| format!(", dataset {d}"))
                .unwrap_or_default(),
            self.filter
                .as_ref()
                .map(|x| format!(", where {x}"))
                .unwrap_or_default(),
            self.std_floor
        )?;
        let q: Vec<String> = QUANTILES
            .iter()
            .map(|q| format!("q{:02}", (q * 100.0).round()))
            .collect();
        for (field, dims) in &self.fields {
            writeln!(f, "\n{field}")?;
            writeln!(
                f,
                "{:>4} {:>8} {:>10} {:>10} {:>10} {:>10} {}",
                "dim",
                "count",
                "mean",
                "std",
                "min",
                "max",
                q.iter()
                    .map(|s| format!("{s:>10}"))
                    .collect::<Vec<_>>()
                    .join(" ")
            )?;
            for (d, s) in dims.iter().enumerate() {
                writeln!(
                    f,
                    "{:>4} {:>8} {:>10.4} {:>10.4}{} {:>10.4} {:>10.4} {}",
                    d,
                    s.count,
                    s.mean,
                    s.std,
                    if s.floored { "*" } else { " " },
                    s.min,
                    s.max,
                    s.quantiles
                        .iter()
                        .map(|v| format!("{v:>10.4}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                )?;
            }
        }
        if self.fields.values().flatten().any(|s| s.floored) {
            writeln!(
                f,
                "\n* std below the floor: normalisation divides by {} instead",
                self.std_floor
            )?;
        }
        Ok(())
    }
}
