//! A fixed-edge histogram that needs no range up front: log-spaced bins, 32 per
//! octave, for |x| in [2^-20, 2^20), mirrored for negatives, one bin around zero
//! and one overflow bin each side. Edges are the same for every episode and every
//! field, so histograms merge by adding counts; quantiles read off the merged
//! histogram are within one bin (about 2.2% of |x|) of the exact value.

use std::collections::BTreeMap;

/// Name of the bin-edge scheme, stored with every histogram.
pub const SCHEME: &str = "log2x32-v1";
const PER_OCTAVE: i32 = 32;
const MIN_EXP: i32 = -20;
const MAX_EXP: i32 = 20;
/// Positive bins are 1..=LAST_FINITE; LAST_FINITE + 1 is the overflow bin.
const LAST_FINITE: i32 = (MAX_EXP - MIN_EXP) * PER_OCTAVE;

/// Smallest magnitude with a bin of its own; below it values share bin 0.
pub fn zero_width() -> f64 {
    (MIN_EXP as f64).exp2()
}

/// Bin index of `x`: 0 around zero, positive bins for positive values, their
/// negatives for negative values. Index order is value order.
pub fn bin_of(x: f64) -> i32 {
    let a = x.abs();
    if a < zero_width() {
        return 0;
    }
    let mut b = ((a.log2() - MIN_EXP as f64) * PER_OCTAVE as f64).floor() as i32 + 1;
    b = b.clamp(1, LAST_FINITE + 1);
    // Float rounding at an edge: nudge so that lo <= |x| < hi holds exactly.
    if b <= LAST_FINITE {
        let (lo, hi) = magnitude_edges(b);
        if a < lo && b > 1 {
            b -= 1;
        } else if a >= hi {
            b += 1;
        }
    }
    if x < 0.0 {
        -b
    } else {
        b
    }
}

/// [lo, hi) of |x| for positive bin `b` (hi is +inf for the overflow bin).
fn magnitude_edges(b: i32) -> (f64, f64) {
    let e = |k: i32| (MIN_EXP as f64 + k as f64 / PER_OCTAVE as f64).exp2();
    if b > LAST_FINITE {
        (e(LAST_FINITE), f64::INFINITY)
    } else {
        (e(b - 1), e(b))
    }
}

/// The value interval [lo, hi] covered by bin `b`.
pub fn edges(b: i32) -> (f64, f64) {
    if b == 0 {
        return (-zero_width(), zero_width());
    }
    let (lo, hi) = magnitude_edges(b.abs());
    if b > 0 {
        (lo, hi)
    } else {
        (-hi, -lo)
    }
}

/// Sparse counts per bin.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Histogram {
    /// Count per non-empty bin, by bin index.
    pub counts: BTreeMap<i32, u64>,
}

impl Histogram {
    /// The histogram of `values`.
    pub fn of(values: &[f64]) -> Histogram {
        let mut h = Histogram::default();
        for v in values {
            *h.counts.entry(bin_of(*v)).or_default() += 1;
        }
        h
    }

    /// Rebuilds a histogram from stored (bin, count) pairs.
    pub fn from_pairs(bins: &[i32], counts: &[i64]) -> Histogram {
        let mut h = Histogram::default();
        for (b, c) in bins.iter().zip(counts) {
            *h.counts.entry(*b).or_default() += (*c).max(0) as u64;
        }
        h
    }

    /// Adds `other`'s counts.
    pub fn merge(&mut self, other: &Histogram) {
        for (b, c) in &other.counts {
            *self.counts.entry(*b).or_default() += c;
        }
    }

    /// Total count.
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }

    /// The nearest-rank `q`-quantile (the ceil(q*n)-th smallest value), estimated
    /// inside its bin by spreading the bin's values evenly over the part of the bin
    /// within [min, max]. `None` when empty.
    pub fn quantile(&self, q: f64, min: f64, max: f64) -> Option<f64> {
        let n = self.total();
        if n == 0 {
            return None;
        }
        let k = ((q.clamp(0.0, 1.0) * n as f64).ceil() as u64).clamp(1, n);
        let mut before = 0u64;
        for (b, c) in &self.counts {
            if before + c >= k {
                let (lo, hi) = edges(*b);
                let (lo, hi) = (lo.max(min), hi.min(max));
                let r = (k - before) as f64 - 0.5;
                return Some((lo + (hi - lo) * r / *c as f64).clamp(min, max));
            }
            before += c;
        }
        Some(max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn bins_are_ordered_and_contain_their_values() {
        for x in [
            0.0, 1e-9, -1e-9, 1.0, -1.0, 0.5, 3.3, -7.25, 1e7, -1e7, 2e6, 1e300,
        ] {
            let b = bin_of(x);
            let (lo, hi) = edges(b);
            assert!(lo <= x && x <= hi, "{x} in bin {b} = [{lo}, {hi}]");
        }
        assert!(bin_of(-2.0) < bin_of(-1.0) && bin_of(-1.0) < bin_of(0.0));
        assert!(bin_of(0.0) < bin_of(1.0) && bin_of(1.0) < bin_of(2.0));
        // 32 bins per octave: about 2.2% relative width.
        let (lo, hi) = edges(bin_of(1.5));
        assert!((hi / lo - 2f64.powf(1.0 / 32.0)).abs() < 1e-12);
    }

    proptest! {
        #[test]
        fn merged_quantiles_are_within_one_bin_of_exact(
            parts in prop::collection::vec(prop::collection::vec(-5.0f64..5.0, 1..80), 1..8),
            q in prop::sample::select(vec![0.01, 0.1, 0.5, 0.9, 0.99]),
        ) {
            let mut all: Vec<f64> = parts.iter().flatten().copied().collect();
            let mut merged = Histogram::default();
            for p in &parts {
                merged.merge(&Histogram::of(p));
            }
            prop_assert_eq!(&merged, &Histogram::of(&all));
            all.sort_by(f64::total_cmp);
            let n = all.len();
            let k = ((q * n as f64).ceil() as usize).clamp(1, n);
            let exact = all[k - 1];
            let (min, max) = (all[0], all[n - 1]);
            let est = merged.quantile(q, min, max).unwrap();
            let (lo, hi) = edges(bin_of(exact));
            let width = hi.min(max) - lo.max(min);
            prop_assert!((est - exact).abs() <= width + 1e-12,
                "q{q}: est {est} exact {exact} bin width {width}");
        }

        #[test]
        fn every_finite_value_lands_in_its_bin(x in prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO) {
            let (lo, hi) = edges(bin_of(x));
            prop_assert!(lo <= x && x <= hi);
        }
    }
}
