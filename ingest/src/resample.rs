//! Putting streams recorded on their own clocks onto one clock: for each step time,
//! the latest sample at or before it, within a tolerance.

/// Samples of one topic, sorted by stamp (nanoseconds).
#[derive(Debug, Clone, Default)]
pub struct Stream<T> {
    /// Sample times, ascending.
    pub stamps: Vec<u64>,
    /// Samples, parallel to `stamps`.
    pub values: Vec<T>,
}

impl<T> Stream<T> {
    /// Builds a stream from unsorted (stamp, value) pairs; equal stamps keep their order.
    pub fn from_unsorted(mut pairs: Vec<(u64, T)>) -> Self {
        pairs.sort_by_key(|(t, _)| *t);
        let (stamps, values) = pairs.into_iter().unzip();
        Stream { stamps, values }
    }

    /// Index of the latest sample with stamp <= `t` and `t - stamp <= tolerance`.
    pub fn latest_at(&self, t: u64, tolerance: u64) -> Option<usize> {
        let i = self.stamps.partition_point(|s| *s <= t);
        let i = i.checked_sub(1)?;
        (t - self.stamps[i] <= tolerance).then_some(i)
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }
}

/// Median interval between consecutive stamps (ns); `None` with fewer than two.
pub fn median_period(stamps: &[u64]) -> Option<u64> {
    let mut d: Vec<u64> = stamps
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0)
        .collect();
    if d.is_empty() {
        return None;
    }
    d.sort_unstable();
    Some(d[d.len() / 2])
}

/// Step times at a fixed rate from `start` to `end` inclusive.
pub fn fixed_clock(start: u64, end: u64, period: u64) -> Vec<u64> {
    (0..)
        .map(|k| start + k * period)
        .take_while(|t| *t <= end)
        .collect()
}

/// Splits ascending `stamps` into runs wherever consecutive stamps are more than
/// `gap` apart; returns (first, last) stamp of each run.
pub fn split_on_gap(stamps: &[u64], gap: u64) -> Vec<(u64, u64)> {
    let mut runs = Vec::new();
    let Some(&first) = stamps.first() else {
        return runs;
    };
    let (mut start, mut prev) = (first, first);
    for &s in &stamps[1..] {
        if s - prev > gap {
            runs.push((start, prev));
            start = s;
        }
        prev = s;
    }
    runs.push((start, prev));
    runs
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn latest_at_respects_tolerance() {
        let s = Stream::from_unsorted(vec![(30, 'c'), (10, 'a'), (20, 'b')]);
        assert_eq!(s.latest_at(25, 10), Some(1));
        assert_eq!(s.latest_at(20, 0), Some(1));
        assert_eq!(s.latest_at(5, 100), None);
        assert_eq!(s.latest_at(45, 10), None);
    }

    #[test]
    fn gaps_split_runs() {
        assert_eq!(
            split_on_gap(&[0, 1, 2, 10, 11, 30], 5),
            vec![(0, 2), (10, 11), (30, 30)]
        );
        assert!(split_on_gap(&[], 5).is_empty());
    }

    proptest! {
        #[test]
        fn latest_at_equals_brute_force(mut stamps in proptest::collection::vec(0u64..1000, 0..40), t in 0u64..1100, tol in 0u64..200) {
            stamps.sort_unstable();
            let s = Stream::from_unsorted(stamps.iter().map(|x| (*x, ())).collect());
            let brute = (0..stamps.len()).rev().find(|&i| stamps[i] <= t).filter(|&i| t - stamps[i] <= tol);
            let got = s.latest_at(t, tol);
            prop_assert_eq!(got.map(|i| stamps[i]), brute.map(|i| stamps[i]));
        }
    }
}
