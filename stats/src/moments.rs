//! Mergeable moments: count, mean, M2 (sum of squared deviations), min, max.

use serde::Serialize;

/// Moments of a set of values; two sets merge exactly (Chan et al.'s parallel
/// variance formula), so per-episode moments combine into any selection's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Moments {
    /// Values summarised (0: empty, and then `mean` and `m2` are 0).
    pub count: u64,
    /// Their mean.
    pub mean: f64,
    /// Sum of squared deviations from the mean.
    pub m2: f64,
    /// Smallest value (+inf when empty).
    pub min: f64,
    /// Largest value (-inf when empty).
    pub max: f64,
}

impl Default for Moments {
    fn default() -> Self {
        Moments {
            count: 0,
            mean: 0.0,
            m2: 0.0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
        }
    }
}

impl Moments {
    /// Moments of `values`, two-pass (mean first, then deviations) for accuracy.
    pub fn of(values: &[f64]) -> Moments {
        if values.is_empty() {
            return Moments::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let m2 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
        Moments {
            count: values.len() as u64,
            mean,
            m2,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }

    /// The moments of the union of the two sets.
    pub fn merge(&self, other: &Moments) -> Moments {
        if other.count == 0 {
            return *self;
        }
        if self.count == 0 {
            return *other;
        }
        let (na, nb) = (self.count as f64, other.count as f64);
        let n = na + nb;
        let delta = other.mean - self.mean;
        Moments {
            count: self.count + other.count,
            mean: self.mean + delta * nb / n,
            m2: self.m2 + other.m2 + delta * delta * na * nb / n,
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }

    /// Population variance (M2 / n; 0 when empty).
    pub fn variance(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.m2 / self.count as f64
        }
    }

    /// Population standard deviation.
    pub fn std(&self) -> f64 {
        self.variance().sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
    }

    proptest! {
        #[test]
        fn merged_moments_equal_moments_of_all_rows(
            parts in prop::collection::vec(
                prop::collection::vec(-1000.0f64..1000.0, 0..60), 1..12),
            offset in -1e4f64..1e4,
        ) {
            let parts: Vec<Vec<f64>> = parts
                .into_iter()
                .map(|p| p.into_iter().map(|v| v + offset).collect())
                .collect();
            let all: Vec<f64> = parts.iter().flatten().copied().collect();
            let merged = parts.iter().map(|p| Moments::of(p)).fold(Moments::default(), |a, b| a.merge(&b));
            let direct = Moments::of(&all);
            prop_assert_eq!(merged.count, direct.count);
            if direct.count > 0 {
                prop_assert!(close(merged.mean, direct.mean, 1e-9), "{} vs {}", merged.mean, direct.mean);
                prop_assert!(close(merged.std(), direct.std(), 1e-9), "{} vs {}", merged.std(), direct.std());
                prop_assert_eq!(merged.min, direct.min);
                prop_assert_eq!(merged.max, direct.max);
            }
        }
    }

    #[test]
    fn known_values() {
        let m = Moments::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(
            (m.count, m.mean, m.m2, m.min, m.max),
            (4, 2.5, 5.0, 1.0, 4.0)
        );
        assert!((m.std() - 1.118033988749895).abs() < 1e-15);
        assert_eq!(Moments::default().merge(&m), m);
    }
}
