//! Statistics of a selection of episodes, merged from `episode_stats`.

use crate::error::StatsError;
use crate::histogram::{Histogram, SCHEME};
use crate::moments::Moments;
use crate::summary::{DimStats, DimSummary, QUANTILES, STD_FLOOR};
use deltalake::arrow::array::AsArray;
use deltalake::arrow::compute::cast;
use deltalake::arrow::datatypes::{DataType, Field, Float64Type, Int32Type, Int64Type};
use raid_schemas::columns::{episode_stats as st, episodes as e};
use raid_schemas::layout::{EPISODES, EPISODE_STATS};
use raid_store::columns::{i64s, strings};
use raid_store::output::query_read_only;
use raid_store::session::sql_literal;
use raid_store::{SessionOptions, Store};
use serde::Serialize;
use std::collections::BTreeMap;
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
    let (episodes, merged) = merged_stats(store, &selection).await?;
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
pub async fn merged_stats(
    store: &Store,
    selection: &str,
) -> Result<(usize, BTreeMap<String, Vec<DimStats>>), StatsError> {
    let ctx = store.session(SessionOptions::default()).await?;
    let q = format!(
        "SELECT * FROM {EPISODE_STATS} WHERE {} IN ({selection}) ORDER BY {}, {}, {}",
        st::EPISODE_ID,
        st::EPISODE_ID,
        st::FIELD,
        st::DIM
    );
    let mut out: BTreeMap<String, Vec<DimStats>> = BTreeMap::new();
    let mut episodes = std::collections::HashSet::new();
    let list = |t: DataType| DataType::List(Arc::new(Field::new("item", t, true)));
    for b in query_read_only(&ctx, &q).await? {
        let ep = strings(&b, st::EPISODE_ID)?;
        let field = strings(&b, st::FIELD)?;
        let dim = i64s(&b, st::DIM)?;
        let count = i64s(&b, st::COUNT)?;
        let f64col = |name: &str| -> Result<Vec<f64>, StatsError> {
            let c = cast(
                b.column_by_name(name).expect("stats column"),
                &DataType::Float64,
            )?;
            Ok(c.as_primitive::<Float64Type>().values().to_vec())
        };
        let (mean, m2, min, max) = (
            f64col(st::MEAN)?,
            f64col(st::M2)?,
            f64col(st::MIN)?,
            f64col(st::MAX)?,
        );
        let scheme = strings(&b, st::HIST_SCHEME)?;
        let bins = cast(
            b.column_by_name(st::HIST_BINS).expect("bins"),
            &list(DataType::Int32),
        )?;
        let counts = cast(
            b.column_by_name(st::HIST_COUNTS).expect("counts"),
            &list(DataType::Int64),
        )?;
        let (bins, counts) = (bins.as_list::<i32>(), counts.as_list::<i32>());
        for i in 0..b.num_rows() {
            if scheme.value(i) != SCHEME {
                return Err(StatsError::Invalid(format!(
                    "episode {}: histogram scheme `{}` is not `{SCHEME}`; run `raidstore stats --recompute`",
                    ep.value(i),
                    scheme.value(i)
                )));
            }
            episodes.insert(ep.value(i).to_string());
            let hist = Histogram::from_pairs(
                bins.value(i).as_primitive::<Int32Type>().values(),
                counts.value(i).as_primitive::<Int64Type>().values(),
            );
            let d = DimStats {
                moments: Moments {
                    count: count.value(i).max(0) as u64,
                    mean: mean[i],
                    m2: m2[i],
                    min: min[i],
                    max: max[i],
                },
                hist,
            };
            let dims = out.entry(field.value(i).to_string()).or_default();
            let k = dim.value(i).max(0) as usize;
            if dims.len() <= k {
                dims.resize(k + 1, DimStats::default());
            }
            dims[k].merge(&d);
        }
    }
    Ok((episodes.len(), out))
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
