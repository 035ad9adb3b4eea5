//! Running top-k (largest scores) for a block of queries.

/// The `k` best (score, row) pairs of each of `m` queries, best first. Empty slots
/// hold score `-inf` and row `u32::MAX`.
#[derive(Debug, Clone)]
pub struct TopK {
    k: usize,
    /// m * k scores, descending per query.
    pub scores: Vec<f32>,
    /// m * k rows.
    pub rows: Vec<u32>,
}

/// Row value of an empty slot.
pub const EMPTY: u32 = u32::MAX;

impl TopK {
    /// Empty lists for `m` queries.
    pub fn new(m: usize, k: usize) -> Self {
        TopK {
            k,
            scores: vec![f32::NEG_INFINITY; m * k],
            rows: vec![EMPTY; m * k],
        }
    }

    /// Neighbours kept per query (the `k` of top-k).
    pub fn k(&self) -> usize {
        self.k
    }

    /// The score a candidate of query `q` must beat to enter its list.
    #[inline]
    pub fn threshold(&self, q: usize) -> f32 {
        self.scores[q * self.k + self.k - 1]
    }

    /// Offers (score, row) to query `q`'s list (the caller checked the threshold).
    /// Equal scores keep the earlier offer first.
    #[inline]
    pub fn insert(&mut self, q: usize, score: f32, row: u32) {
        let base = q * self.k;
        let s = &mut self.scores[base..base + self.k];
        let r = &mut self.rows[base..base + self.k];
        let mut pos = self.k - 1;
        while pos > 0 && score > s[pos - 1] {
            s[pos] = s[pos - 1];
            r[pos] = r[pos - 1];
            pos -= 1;
        }
        s[pos] = score;
        r[pos] = row;
    }

    /// Merges `other` (same m, k; rows from a later key range) into `self`.
    pub fn merge(&mut self, other: &TopK) {
        let m = self.scores.len() / self.k.max(1);
        for q in 0..m {
            for j in 0..self.k {
                let (s, r) = (other.scores[q * self.k + j], other.rows[q * self.k + j]);
                if r == EMPTY || s <= self.threshold(q) {
                    break;
                }
                self.insert(q, s, r);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_best_in_order_and_merges() {
        let mut t = TopK::new(1, 3);
        for (i, s) in [0.1f32, 0.5, 0.3, 0.9, 0.5].iter().enumerate() {
            if *s > t.threshold(0) {
                t.insert(0, *s, i as u32);
            }
        }
        assert_eq!(t.scores, vec![0.9, 0.5, 0.5]);
        assert_eq!(t.rows, vec![3, 1, 4]);
        let mut u = TopK::new(1, 3);
        u.insert(0, 0.7, 10);
        t.merge(&u);
        assert_eq!(t.rows, vec![3, 10, 1]);
        let e = TopK::new(1, 3);
        t.merge(&e);
        assert_eq!(t.rows, vec![3, 10, 1]);
    }
}
