//! Statistics of the exported features, per episode and merged, in LeRobot's
//! keys (min, max, mean, std, count, q01, q10, q50, q90, q99).
//!
//! Numeric features use raidstore's mergeable statistics ([`DimStats`]: moments and
//! the fixed-edge histogram the `episode_stats` table holds), so merging episodes
//! is exact and the quantiles are read off the merged histogram, never averaged.
//! Frames get an exact 256-bin histogram per channel; their values are in [0, 1]
//! (pixel / 255) with shape (3, 1, 1), as lerobot's.

use super::layout::StatKind;
use raid_stats::{DimStats, QUANTILES};
use serde_json::{json, Value};

/// LeRobot's names of the [`QUANTILES`].
pub const QUANTILE_KEYS: [&str; 5] = ["q01", "q10", "q50", "q90", "q99"];

/// Statistics of one feature.
#[derive(Debug, Clone, PartialEq)]
pub enum FeatureStats {
    /// One [`DimStats`] per dimension.
    Vector(Vec<DimStats>),
    /// Pixel histograms.
    Image(ImageHist),
}

/// Counts of each pixel value per RGB channel, and the frames counted.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageHist {
    /// `counts[c][v]`: pixels of channel `c` with value `v`.
    pub counts: Vec<[u64; 256]>,
    /// Frames counted.
    pub frames: u64,
}

impl ImageHist {
    /// The histogram of `frames` packed RGB frames in `pixels`.
    pub fn of(pixels: &[u8], frames: u64) -> ImageHist {
        let mut counts = vec![[0u64; 256]; 3];
        let (r, rest) = counts.split_at_mut(1);
        let (g, b) = rest.split_at_mut(1);
        let (r, g, b) = (&mut r[0], &mut g[0], &mut b[0]);
        for px in pixels.chunks_exact(3) {
            r[px[0] as usize] += 1;
            g[px[1] as usize] += 1;
            b[px[2] as usize] += 1;
        }
        ImageHist { counts, frames }
    }

    /// Adds `other`'s counts.
    pub fn merge(&mut self, other: &ImageHist) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
        self.frames += other.frames;
    }

    /// The summary of channel `c`: min, max, mean, std, quantiles, in [0, 1].
    fn channel(&self, c: usize) -> Summary1 {
        let h = &self.counts[c];
        let n: u64 = h.iter().sum();
        if n == 0 {
            return Summary1::default();
        }
        let (mut sum, mut sq) = (0f64, 0f64);
        for (v, k) in h.iter().enumerate() {
            let (v, k) = (v as f64, *k as f64);
            sum += v * k;
            sq += v * v * k;
        }
        let mean = sum / n as f64;
        let var = (sq / n as f64 - mean * mean).max(0.0);
        let min = h.iter().position(|k| *k > 0).unwrap_or(0) as f64;
        let max = h.iter().rposition(|k| *k > 0).unwrap_or(0) as f64;
        // Nearest rank: the ceil(q n)-th smallest value.
        let quantile = |q: f64| {
            let rank = ((q * n as f64).ceil() as u64).clamp(1, n);
            let mut before = 0;
            for (v, k) in h.iter().enumerate() {
                before += k;
                if before >= rank {
                    return v as f64;
                }
            }
            max
        };
        Summary1 {
            min: min / 255.0,
            max: max / 255.0,
            mean: mean / 255.0,
            std: var.sqrt() / 255.0,
            quantiles: QUANTILES.iter().map(|q| quantile(*q) / 255.0).collect(),
        }
    }
}

/// One dimension's numbers.
#[derive(Debug, Clone, Default, PartialEq)]
struct Summary1 {
    min: f64,
    max: f64,
    mean: f64,
    std: f64,
    quantiles: Vec<f64>,
}

/// A feature's statistics as LeRobot stores them: one value per dimension (or
/// channel) for each statistic, and the count.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// What kind of feature.
    pub kind: StatKind,
    /// Smallest values.
    pub min: Vec<f64>,
    /// Largest values.
    pub max: Vec<f64>,
    /// Means.
    pub mean: Vec<f64>,
    /// Population standard deviations.
    pub std: Vec<f64>,
    /// Frames summarised.
    pub count: u64,
    /// For each of [`QUANTILE_KEYS`], one value per dimension.
    pub quantiles: Vec<Vec<f64>>,
}

impl FeatureStats {
    /// Statistics of a `dim`-wide vector feature whose rows are packed in `values`.
    pub fn of_rows(values: &[f32], dim: usize) -> FeatureStats {
        let rows = values.len().checked_div(dim).unwrap_or(0);
        FeatureStats::Vector(
            (0..dim)
                .map(|d| {
                    let col: Vec<f64> = (0..rows).map(|r| values[r * dim + d] as f64).collect();
                    DimStats::of(&col)
                })
                .collect(),
        )
    }

    /// Statistics of a one-wide feature with values `values`.
    pub fn of_values(values: impl IntoIterator<Item = f64>) -> FeatureStats {
        let v: Vec<f64> = values.into_iter().collect();
        FeatureStats::Vector(vec![DimStats::of(&v)])
    }

    /// Adds `other` (the union of both sets of frames).
    pub fn merge(&mut self, other: &FeatureStats) {
        match (self, other) {
            (FeatureStats::Vector(a), FeatureStats::Vector(b)) => {
                for (x, y) in a.iter_mut().zip(b) {
                    x.merge(y);
                }
            }
            (FeatureStats::Image(a), FeatureStats::Image(b)) => a.merge(b),
            _ => unreachable!("a feature's statistics keep their kind"),
        }
    }

    /// The summary LeRobot stores, for a feature of kind `kind`.
    pub fn summary(&self, kind: StatKind) -> Summary {
        let dims: Vec<Summary1> = match self {
            FeatureStats::Vector(d) => d
                .iter()
                .map(|s| {
                    let m = s.summary();
                    Summary1 {
                        min: m.min,
                        max: m.max,
                        mean: m.mean,
                        std: m.std,
                        quantiles: m.quantiles,
                    }
                })
                .collect(),
            FeatureStats::Image(h) => (0..h.counts.len()).map(|c| h.channel(c)).collect(),
        };
        let count = match self {
            FeatureStats::Vector(d) => d.first().map_or(0, |s| s.moments.count),
            FeatureStats::Image(h) => h.frames,
        };
        Summary {
            kind,
            min: dims.iter().map(|d| d.min).collect(),
            max: dims.iter().map(|d| d.max).collect(),
            mean: dims.iter().map(|d| d.mean).collect(),
            std: dims.iter().map(|d| d.std).collect(),
            count,
            quantiles: (0..QUANTILES.len())
                .map(|q| {
                    dims.iter()
                        .map(|d| d.quantiles.get(q).copied().unwrap_or(f64::NAN))
                        .collect()
                })
                .collect(),
        }
    }
}

impl Summary {
    /// The JSON of one statistic's values: a list per dimension, `[[[v]], ...]` for
    /// images, integers for the min and max of integer features.
    fn values(&self, v: &[f64], integral: bool) -> Value {
        match self.kind {
            StatKind::Image => Value::Array(v.iter().map(|x| json!([[x]])).collect()),
            StatKind::Int if integral => {
                Value::Array(v.iter().map(|x| json!(x.round() as i64)).collect())
            }
            _ => json!(v),
        }
    }

    /// The feature's entry of `stats.json`.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        m.insert("min".into(), self.values(&self.min, true));
        m.insert("max".into(), self.values(&self.max, true));
        m.insert("mean".into(), self.values(&self.mean, false));
        m.insert("std".into(), self.values(&self.std, false));
        m.insert("count".into(), json!([self.count]));
        for (k, q) in QUANTILE_KEYS.iter().zip(&self.quantiles) {
            m.insert(k.to_string(), self.values(q, false));
        }
        Value::Object(m)
    }
}

/// `stats.json`: every feature's summary under its key.
pub fn stats_json(keys: &[(String, StatKind)], stats: &[FeatureStats]) -> Value {
    let mut m = serde_json::Map::new();
    for ((key, kind), s) in keys.iter().zip(stats) {
        m.insert(key.clone(), s.summary(*kind).to_json());
    }
    Value::Object(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_statistics_are_exact_per_channel() {
        // Two 1x2 frames: R = 0, 255, 0, 255; G = 51 always; B = 0, 0, 0, 255.
        let px = [0, 51, 0, 255, 51, 0, 0, 51, 0, 255, 51, 255];
        let mut h = ImageHist::of(&px[..6], 1);
        h.merge(&ImageHist::of(&px[6..], 1));
        let s = FeatureStats::Image(h).summary(StatKind::Image);
        assert_eq!(s.count, 2);
        assert_eq!(s.min, [0.0, 0.2, 0.0]);
        assert_eq!(s.max, [1.0, 0.2, 1.0]);
        assert_eq!(s.mean, [0.5, 0.2, 0.25]);
        assert!((s.std[0] - 0.5).abs() < 1e-12 && s.std[1].abs() < 1e-12);
        assert_eq!(s.quantiles[2], [0.0, 0.2, 0.0]); // q50: the 2nd of 4 values
        assert_eq!(s.quantiles[4], [1.0, 0.2, 1.0]);
        let j = s.to_json();
        assert_eq!(j["min"], json!([[[0.0]], [[0.2]], [[0.0]]]));
        assert_eq!(j["count"], json!([2]));
    }

    #[test]
    fn vector_statistics_merge_like_all_rows_at_once() {
        let rows = [1.0f32, 10.0, 2.0, 20.0, 3.0, 30.0, 4.0, 40.0];
        let mut a = FeatureStats::of_rows(&rows[..4], 2);
        a.merge(&FeatureStats::of_rows(&rows[4..], 2));
        let all = FeatureStats::of_rows(&rows, 2);
        let (sa, s) = (a.summary(StatKind::Float), all.summary(StatKind::Float));
        assert_eq!(sa.count, 4);
        assert_eq!(
            (sa.min.clone(), sa.max.clone()),
            (vec![1.0, 10.0], vec![4.0, 40.0])
        );
        assert!((sa.mean[1] - 25.0).abs() < 1e-12);
        assert!((sa.std[0] - s.std[0]).abs() < 1e-12);
        assert_eq!(sa.quantiles, s.quantiles);
        let ints = FeatureStats::of_values([0.0, 1.0, 2.0]).summary(StatKind::Int);
        assert_eq!(ints.to_json()["max"], json!([2]));
        assert_eq!(ints.to_json()["mean"], json!([1.0]));
    }
}
