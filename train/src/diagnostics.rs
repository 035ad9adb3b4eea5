//! Retrieval diagnostics of a run: how close each split's top-1 neighbour is,
//! and the validation error by decile of that closeness, next to the error of
//! the retrieved actions' mean (the kNN prior). They show where retrieval helps
//! and where it hurts.

use crate::data::{Prepared, Split, A};
use crate::model::{knn, Retrieved};
use raid_schemas::run::{RetrievalDiagnostics, SimilarityDecile, SimilarityDistribution};
use tch::Device;

/// Bins of the similarity histograms.
pub const BINS: usize = 20;
/// Groups of validation queries by top-1 similarity.
pub const DECILES: usize = 10;
/// The quantiles a distribution records.
pub const QUANTILES: [f64; 7] = [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0];

/// The diagnostics of `data` for validation predictions `val_predictions`
/// (n_val x 7, z-scored).
pub fn diagnostics(data: &Prepared, val_predictions: &[f32]) -> RetrievalDiagnostics {
    let train = data.train.top1_sims(data.k);
    let val = data.val.top1_sims(data.k);
    let edges = bin_edges(train.iter().chain(&val).copied());
    RetrievalDiagnostics {
        train_top1: distribution(&train, &edges),
        val_top1: distribution(&val, &edges),
        val_by_decile: deciles(&data.val, data.k, val_predictions),
        bin_edges: edges,
    }
}

/// [`BINS`] equal bins from the lowest to the highest value (a narrow band
/// around a single value).
fn bin_edges(values: impl Iterator<Item = f32>) -> Vec<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v as f64), hi.max(v as f64))
    });
    let (lo, hi) = match (lo.is_finite(), hi - lo > 1e-9) {
        (false, _) => (-1.0, 1.0),
        (true, false) => (lo - 1e-3, lo + 1e-3),
        (true, true) => (lo, hi),
    };
    (0..=BINS)
        .map(|i| lo + (hi - lo) * i as f64 / BINS as f64)
        .collect()
}

/// Count, mean, quantiles and histogram over `edges` of `values`.
fn distribution(values: &[f32], edges: &[f64]) -> SimilarityDistribution {
    let mut sorted: Vec<f64> = values.iter().map(|v| *v as f64).collect();
    sorted.sort_by(f64::total_cmp);
    let bins = edges.len() - 1;
    let (lo, hi) = (edges[0], edges[bins]);
    let mut histogram = vec![0; bins];
    for v in &sorted {
        let i = ((v - lo) / (hi - lo) * bins as f64).floor() as isize;
        histogram[i.clamp(0, bins as isize - 1) as usize] += 1;
    }
    SimilarityDistribution {
        queries: sorted.len(),
        mean: sorted.iter().sum::<f64>() / sorted.len().max(1) as f64,
        quantiles: QUANTILES.iter().map(|q| quantile(&sorted, *q)).collect(),
        histogram,
    }
}

/// The `q` quantile of ascending `sorted`, linearly interpolated (NaN if empty).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => f64::NAN,
        n => {
            let at = q * (n - 1) as f64;
            let (i, frac) = (at.floor() as usize, at.fract());
            let next = sorted[(i + 1).min(n - 1)];
            sorted[i] + (next - sorted[i]) * frac
        }
    }
}

/// The validation queries in [`DECILES`] groups of equal size (by rank of
/// top-1 similarity, least similar first), with the model's and the kNN
/// prior's MSE in each. Fewer groups when there are fewer queries.
fn deciles(val: &Split, k: usize, predictions: &[f32]) -> Vec<SimilarityDecile> {
    let top1 = val.top1_sims(k);
    let prior = knn_predictions(val, k);
    let n = top1.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|a, b| top1[*a].total_cmp(&top1[*b]).then(a.cmp(b)));
    (0..DECILES)
        .filter_map(|g| {
            let group = &order[g * n / DECILES..(g + 1) * n / DECILES];
            let sims = group.iter().map(|q| top1[*q] as f64);
            (!group.is_empty()).then(|| SimilarityDecile {
                decile: g + 1,
                queries: group.len(),
                min_similarity: sims.clone().fold(f64::INFINITY, f64::min),
                max_similarity: sims.fold(f64::NEG_INFINITY, f64::max),
                val_mse: mean_sq(group, predictions, val),
                knn_mse: mean_sq(group, &prior, val),
            })
        })
        .collect()
}

/// Mean over `queries` and the 7 dims of (prediction − target)², for
/// `predictions` of every query of `val` (n x 7).
fn mean_sq(queries: &[usize], predictions: &[f32], val: &Split) -> f64 {
    let mut sum = 0f64;
    for &q in queries {
        let (p, y) = (&predictions[q * A..(q + 1) * A], &val.y[q * A..(q + 1) * A]);
        sum += p
            .iter()
            .zip(y)
            .map(|(p, y)| ((p - y) as f64).powi(2))
            .sum::<f64>();
    }
    sum / (queries.len() * A).max(1) as f64
}

/// What the kNN baseline predicts for every query of `s` (n x 7): [`knn`].
fn knn_predictions(s: &Split, k: usize) -> Vec<f32> {
    let nb = Retrieved::from_slices(k, s.neighbours(), Device::Cpu);
    let mean = knn(&nb.actions, &nb.valid);
    Vec::<f32>::try_from(mean.flatten(0, -1)).expect("f32 tensor")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{prepare, tests::toy_payload};
    use raid_schemas::Protocol;

    #[test]
    fn quantiles_interpolate_and_histograms_count_every_query() {
        let sorted = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(quantile(&sorted, 0.5), 1.5);
        assert_eq!(quantile(&sorted, 1.0), 3.0);
        assert!(quantile(&[], 0.5).is_nan());
        let edges = bin_edges([0.5f32, 0.9, 0.7].into_iter());
        assert_eq!(edges.len(), BINS + 1);
        assert!((edges[0] - 0.5).abs() < 1e-6 && (edges[BINS] - 0.9).abs() < 1e-6);
        let d = distribution(&[0.5, 0.9, 0.7, 0.9], &edges);
        assert_eq!(d.histogram.iter().sum::<usize>(), 4);
        assert_eq!((d.histogram[0], d.histogram[BINS - 1]), (1, 2));
        assert_eq!(d.quantiles.len(), QUANTILES.len());
        let one = bin_edges([0.8f32, 0.8].into_iter());
        assert!(one[0] < 0.8 && one[BINS] > 0.8);
    }

    #[test]
    fn deciles_split_validation_by_similarity_and_score_model_and_knn() {
        let p = toy_payload(12, 10, false);
        let data = prepare(&p, Protocol::Honest, 3).unwrap();
        let n = data.val.len();
        // Predict the targets exactly: the model's MSE is 0 in every decile.
        let d = diagnostics(&data, &data.val.y);
        assert_eq!(d.val_by_decile.len(), DECILES);
        assert_eq!(d.val_by_decile.iter().map(|g| g.queries).sum::<usize>(), n);
        assert!(d.val_by_decile.iter().all(|g| g.val_mse == 0.0));
        for w in d.val_by_decile.windows(2) {
            assert!(w[0].max_similarity <= w[1].min_similarity, "{w:?}");
        }
        // Predict zeros: the MSE is the mean square target of the decile.
        let zeros = vec![0f32; n * A];
        let d = diagnostics(&data, &zeros);
        let total: f64 = d
            .val_by_decile
            .iter()
            .map(|g| g.val_mse * g.queries as f64)
            .sum::<f64>()
            / n as f64;
        let want = data.val.y.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / (n * A) as f64;
        assert!((total - want).abs() < 1e-9, "{total} vs {want}");
        assert_eq!(d.train_top1.queries, data.train.len());
        assert_eq!(d.val_top1.histogram.iter().sum::<usize>(), n);
        // With no more steps than feature dims, the toy's neighbours share the
        // query's step and so its action: the prior is exact.
        let p = toy_payload(12, 4, false);
        let data = prepare(&p, Protocol::Honest, 3).unwrap();
        let d = diagnostics(&data, &data.val.y);
        assert!(!d.val_by_decile.is_empty());
        assert!(
            d.val_by_decile.iter().all(|g| g.knn_mse < 1e-9),
            "{:?}",
            d.val_by_decile
        );
    }
}
