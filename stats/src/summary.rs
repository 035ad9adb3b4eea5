//! Per-dimension statistics of a field, merged over episodes, and the numbers
//! later stages use (mean, floored std, quantiles).

use crate::histogram::Histogram;
use crate::moments::Moments;
use serde::Serialize;

/// Smallest std used for normalisation. A dimension whose std is below it (a
/// joint or gripper that never moves in the selection) is divided by this floor
/// instead, so z-scores stay bounded; such dimensions are flagged `floored`.
/// Values are in the units of the data (metres, radians, or [-1, 1] actions), where
/// 1e-3 is well below any motion a policy must resolve.
pub const STD_FLOOR: f64 = 1e-3;

/// Quantiles reported for every dimension.
pub const QUANTILES: [f64; 5] = [0.01, 0.10, 0.50, 0.90, 0.99];

/// Mergeable statistics of one dimension.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DimStats {
    /// Count, mean, M2, min, max.
    pub moments: Moments,
    /// Fixed-edge histogram.
    pub hist: Histogram,
}

impl DimStats {
    /// Statistics of `values`.
    pub fn of(values: &[f64]) -> DimStats {
        DimStats {
            moments: Moments::of(values),
            hist: Histogram::of(values),
        }
    }

    /// Adds `other` (the union of both sets).
    pub fn merge(&mut self, other: &DimStats) {
        self.moments = self.moments.merge(&other.moments);
        self.hist.merge(&other.hist);
    }

    /// The summary of these statistics.
    pub fn summary(&self) -> DimSummary {
        let m = &self.moments;
        let std = m.std();
        DimSummary {
            count: m.count,
            mean: m.mean,
            std,
            std_used: std.max(STD_FLOOR),
            floored: std < STD_FLOOR,
            min: m.min,
            max: m.max,
            quantiles: QUANTILES
                .iter()
                .map(|q| self.hist.quantile(*q, m.min, m.max).unwrap_or(f64::NAN))
                .collect(),
        }
    }
}

/// What a consumer of the statistics needs for one dimension.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DimSummary {
    /// Values merged over the selected episodes.
    pub count: u64,
    /// Their mean: what normalising subtracts.
    pub mean: f64,
    /// Population std.
    pub std: f64,
    /// The std to normalise with: `max(std, STD_FLOOR)`.
    pub std_used: f64,
    /// Whether the floor applied.
    pub floored: bool,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// q01, q10, q50, q90, q99 from the merged histogram.
    pub quantiles: Vec<f64>,
}
