//! Putting streams recorded on their own clocks onto one clock: for each step time,
//! the sample nearest to it (or the latest at or before it), within a tolerance.

use std::fmt;
use std::str::FromStr;

/// How a step time picks its sample from a stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Matching {
    /// The sample nearest in time, on either side: right for streams stamped around
    /// the same tick, each jittered both ways.
    #[default]
    Nearest,
    /// The latest sample at or before the step time: causal, for state that holds
    /// until the next message.
    Latest,
}

impl Matching {
    /// The name used on the command line, in mapping files and in `attrs`.
    pub fn as_str(self) -> &'static str {
        match self {
            Matching::Nearest => "nearest",
            Matching::Latest => "latest",
        }
    }

    /// Default tolerance for a clock of `period` ns: half a period for nearest (so a
    /// sample can never serve the neighbouring tick better), one period for latest.
    pub fn default_tolerance(self, period: u64) -> u64 {
        match self {
            Matching::Nearest => period / 2,
            Matching::Latest => period,
        }
    }
}

impl fmt::Display for Matching {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A `--match` / `matching` that names no rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown match `{0}` (expected: nearest, latest)")]
pub struct UnknownMatching(pub String);

impl FromStr for Matching {
    type Err = UnknownMatching;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "nearest" => Ok(Matching::Nearest),
            "latest" => Ok(Matching::Latest),
            other => Err(UnknownMatching(other.to_string())),
        }
    }
}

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

    /// Index of the sample with the smallest `|t - stamp|`, if that is <= `tolerance`.
    /// A tie between a sample before and one after `t` goes to the one before (the
    /// causal choice); among equal stamps the last, as in [`Stream::latest_at`].
    pub fn nearest(&self, t: u64, tolerance: u64) -> Option<usize> {
        let after = self.stamps.partition_point(|s| *s <= t);
        let before = after.checked_sub(1);
        // Last of the run of samples sharing the first stamp after `t`.
        let after = self
            .stamps
            .get(after)
            .map(|&s| self.stamps.partition_point(|x| *x <= s) - 1);
        let best = match (before, after) {
            (Some(b), Some(a)) if self.stamps[a] - t < t - self.stamps[b] => a,
            (Some(b), _) => b,
            (None, a) => a?,
        };
        (self.stamps[best].abs_diff(t) <= tolerance).then_some(best)
    }

    /// Index of the sample `how` picks for step time `t` within `tolerance`.
    pub fn at(&self, t: u64, tolerance: u64, how: Matching) -> Option<usize> {
        match how {
            Matching::Nearest => self.nearest(t, tolerance),
            Matching::Latest => self.latest_at(t, tolerance),
        }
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
    fn nearest_looks_both_ways_within_tolerance() {
        let s = Stream::from_unsorted(vec![(30, 'c'), (10, 'a'), (20, 'b')]);
        assert_eq!(
            s.nearest(18, 5),
            Some(1),
            "after, 2 away, beats before, 8 away"
        );
        assert_eq!(s.nearest(12, 5), Some(0));
        assert_eq!(s.nearest(5, 5), Some(0), "before the first sample");
        assert_eq!(s.nearest(36, 5), None);
        assert_eq!(
            s.nearest(15, 5),
            Some(0),
            "a tie goes to the earlier sample"
        );
        assert_eq!(s.nearest(15, 4), None);
        assert!(Stream::<()>::default().nearest(0, 100).is_none());
    }

    #[test]
    fn nearest_takes_the_last_of_equal_stamps() {
        let s = Stream::from_unsorted(vec![(10, 'a'), (10, 'b'), (20, 'c'), (20, 'd')]);
        assert_eq!(s.nearest(11, 100), Some(1));
        assert_eq!(s.nearest(19, 100), Some(3));
        assert_eq!(s.latest_at(11, 100), Some(1));
    }

    #[test]
    fn jittered_stamps_pair_with_their_own_tick() {
        // Two streams around a 50 ms clock, each off by 1-3 ms either way: nearest
        // pairs tick k with sample k; latest-at-or-before takes k-1 whenever the
        // sample is stamped after the tick.
        let ms = 1_000_000u64;
        let jitter = [2i64, -3, 1, -1, 3, -2, 2, 1];
        let ticks: Vec<u64> = (0..8).map(|k| 1_000 * ms + k * 50 * ms).collect();
        let s = Stream::from_unsorted(
            ticks
                .iter()
                .zip(jitter)
                .enumerate()
                .map(|(k, (&t, j))| (t.checked_add_signed(j * ms as i64).unwrap(), k))
                .collect(),
        );
        for (k, &t) in ticks.iter().enumerate() {
            let tol = Matching::Nearest.default_tolerance(50 * ms);
            assert_eq!(
                s.at(t, tol, Matching::Nearest).map(|i| s.values[i]),
                Some(k)
            );
            let late = s.at(t, 60 * ms, Matching::Latest).map(|i| s.values[i]);
            if jitter[k] > 0 {
                assert_eq!(late, k.checked_sub(1));
            } else {
                assert_eq!(late, Some(k));
            }
        }
    }

    #[test]
    fn matching_names_round_trip() {
        for m in [Matching::Nearest, Matching::Latest] {
            assert_eq!(m.as_str().parse::<Matching>(), Ok(m));
        }
        assert!("closest"
            .parse::<Matching>()
            .unwrap_err()
            .to_string()
            .contains("nearest, latest"));
        assert_eq!(Matching::default(), Matching::Nearest);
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

        #[test]
        fn nearest_equals_brute_force(values in proptest::collection::vec(0u64..1000, 0..40), t in 0u64..1100, tol in 0u64..200) {
            let s = Stream::from_unsorted(values.iter().enumerate().map(|(i, x)| (*x, i)).collect());
            // Smallest distance, then the earlier stamp, then the last sample written.
            let brute = (0..s.len())
                .min_by_key(|&i| (s.stamps[i].abs_diff(t), s.stamps[i], std::cmp::Reverse(s.values[i])))
                .filter(|&i| s.stamps[i].abs_diff(t) <= tol);
            let got = s.nearest(t, tol);
            prop_assert_eq!(got.map(|i| s.values[i]), brute.map(|i| s.values[i]));
            if let Some(i) = got {
                prop_assert!(s.stamps.iter().all(|x| x.abs_diff(t) >= s.stamps[i].abs_diff(t)));
            }
        }
    }
}
